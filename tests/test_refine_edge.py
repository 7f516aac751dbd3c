"""The refinement at the frame's edge (RefineConfig.min_overlap): the ZNCC over a template's overlap with the frame,
against a direct computation; a chain that follows its point out of the frame, where the point is occluded; and
the old behaviour (min_overlap=None) kept, whose matches stay inside."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from model.refine import RefineConfig, refine_tracks
from model.refine.overlap import masked_zncc
from model.refine.zncc import _normalize


def _direct(region, inside, tmpl, tmask, min_overlap):
    """The ZNCC over the overlap at every position, one position at a time (float64)."""
    s, p = region.shape[0], int(round(len(tmpl) ** 0.5))
    t, tm = tmpl.reshape(p, p).astype(np.float64), tmask.reshape(p, p).astype(bool)
    out = np.full((s - p + 1) ** 2, -2.0)
    for k, (v, u) in enumerate(np.ndindex(s - p + 1, s - p + 1)):
        m = tm & inside[v:v + p, u:u + p].astype(bool)
        if m.sum() < min_overlap * p * p - 0.5:
            continue
        a, b = t[m] - t[m].mean(), region[v:v + p, u:u + p][m].astype(np.float64)
        b = b - b.mean()
        out[k] = (a * b).sum() / (np.linalg.norm(a) * np.linalg.norm(b))
    return out


def test_the_overlap_zncc_equals_a_direct_computation_and_the_full_one_inside():
    rng = np.random.default_rng(0)
    p, s = 7, 15
    region = rng.uniform(0, 255, (3, s, s)).astype(np.float32)
    ox, oy = np.ones((3, s), np.float32), np.ones((3, s), np.float32)
    ox[0, 11:] = 0  # past the right edge
    oy[1, :4] = 0  # past the top edge
    ox[2, :3], oy[2, 12:] = 0, 0  # past a corner
    tmask = np.ones((3, p * p), np.float32)
    tmask[2].reshape(p, p)[:, :2] = 0  # a template taken at its frame's left edge
    tmpl, _ = _normalize(torch.tensor(rng.uniform(0, 255, (3, p * p)), dtype=torch.float32))
    got = masked_zncc(torch.tensor(region), torch.tensor(ox), torch.tensor(oy), tmpl, torch.tensor(tmask), 0.3).numpy()
    for i in range(3):
        want = _direct(region[i], oy[i][:, None] * ox[i][None], tmpl[i].numpy(), tmask[i], 0.3)
        assert np.array_equal(got[i] == -2, want == -2)
        np.testing.assert_allclose(got[i][want > -2], want[want > -2], atol=2e-4)
    # wholly inside with a whole template it is the plain ZNCC (the fast path's score)
    one = torch.ones(3, s)
    full = masked_zncc(torch.tensor(region), one, one, tmpl, torch.ones(3, p * p), 0.3).numpy()
    np.testing.assert_allclose(full[0], _direct(region[0], np.ones((s, s)), tmpl[0].numpy(), np.ones(p * p), 0.3),
                               atol=2e-4)


def _leaving_clip(t=14, size=(64, 96), step=(1.6, 0.3), seed=0):
    """A blurred-noise texture panned so that points near the right edge leave the frame: frames [T, H, W],
    queries [Q, 3] (t=0), true tracks [T, Q, 2] (x, y)."""
    rng = np.random.default_rng(seed)
    h, w = size
    big = cv2.GaussianBlur(rng.uniform(0, 255, (h + 80, w + 80)).astype(np.float32), (0, 0), 1.5)
    shifts = np.arange(t)[:, None] * np.float32(step)[None]
    frames = [cv2.warpAffine(big, np.float32([[1, 0, -40 + s[0]], [0, 1, -40 + s[1]]]), (w, h),
                             flags=cv2.INTER_CUBIC) for s in shifts]
    pts = np.stack([np.linspace(w - 14, w - 4, 6), np.linspace(20, 44, 6)], -1)
    truth = pts[None] + shifts[:, None]
    queries = np.concatenate([np.zeros((len(pts), 1)), pts], 1)
    return (torch.tensor(np.stack(frames), dtype=torch.float32), torch.tensor(queries, dtype=torch.float32),
            torch.tensor(truth, dtype=torch.float32))


def test_a_chain_follows_its_point_out_of_the_frame_and_calls_it_occluded_there():
    frames, queries, truth = _leaving_clip()
    w = frames.shape[-1]
    net = truth.clone()
    net[..., 0] = net[..., 0].clamp(max=w - 0.5)  # a network cannot point past the edge: it sticks there
    cfg = RefineConfig(kind="zncc")
    out, score = refine_tracks(frames[None], net[None], queries[None], cfg)
    out, score = out[0], score[0]
    partly = (truth[..., 0] >= w) & (truth[..., 0] < w + 6)  # just out: most of the template still inside
    assert partly.sum() >= 8
    err = (out - truth).norm(dim=-1)
    assert err[partly].max() < 0.5, err[partly]
    visible = cfg.occluded(np.ones(score.shape, bool), score.numpy(), out.numpy(), frames.shape[1:])
    out_of_frame = truth[..., 0].numpy() >= w
    assert not visible[out_of_frame].any()  # every frame past the edge is called occluded
    inside = ~out_of_frame & (err.numpy() < 0.5)
    assert visible[inside].all()
    # min_overlap=None: the old behaviour, matches stay inside the frame (the sub-pixel fit moves them 1 px at most)
    old, _ = refine_tracks(frames[None], net[None], queries[None], RefineConfig(kind="zncc", min_overlap=None))
    assert truth[..., 0].max() > w + 8 and old[0][..., 0].max() <= w + 1
    assert (old[0] - truth).norm(dim=-1)[partly].median() > 1.5  # against < 0.5 everywhere above


def test_a_point_outside_the_frame_is_occluded_whatever_its_match():
    cfg = RefineConfig(kind="zncc")
    xy = np.array([[5.0, 5.0], [-0.1, 5.0], [5.0, 40.0], [63.9, 39.9]])
    vis = cfg.occluded(np.ones(4, bool), np.array([0.95, 0.95, 0.95, 0.95]), xy, (40, 64))
    assert vis.tolist() == [True, False, False, True]


@pytest.mark.parametrize("v", [0.0, 1.5, -0.2])
def test_min_overlap_is_checked(v):
    with pytest.raises(ValueError, match=r"refine.min_overlap must lie in \(0, 1\] or be None"):
        RefineConfig(min_overlap=v)


def test_a_pseudo_label_that_left_the_frame_is_an_occluded_target():
    from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels

    frames, _, _ = _leaving_clip(t=10, size=(64, 96), step=(2.0, 0.0))
    t, (h, w) = frames.shape[0], frames.shape[1:]
    scale = 4  # the model's frames are a quarter of the refinement's
    shift = torch.arange(t, dtype=torch.float32) * 2.0 / scale  # model px, along x

    def teacher(video, queries):  # the exact motion, held inside the frame as a network's points are
        yx = queries[:, None, :, 1:] + torch.stack([torch.zeros(t), shift], -1)[None, :, None]
        yx[..., 1] = yx[..., 1].clamp(max=w / scale - 0.01)
        return yx, torch.zeros(1, t, queries.shape[1], 64), torch.full((1, t, queries.shape[1], 1), 10.0)

    video = torch.zeros(1, t, h // scale, w // scale, 3)
    mats = torch.eye(3).expand(1, t, 3, 3).clone()
    gray = torch.from_numpy(np.clip(frames.numpy(), 0, 255).astype(np.uint8))[None]
    hw = torch.tensor([[h, w]])

    def labels(refine):
        cfg = PseudoLabelConfig(use_certainty=False, cycle_filter=False, p_first=1.0, p_same_query=1.0,
                                margin=0.0, refine=refine, frame_min_score=0.5, track_min_score=0.0)
        pl = make_pseudo_labels(teacher, video, mats, (h // scale, w // scale), 64, cfg,
                                torch.Generator().manual_seed(0), refine_frames=gray, refine_hw=hw)
        q = pl.query_points[0]
        exact_x = (q[None, :, 2] + shift[:, None]) * scale  # refine px
        return pl, exact_x

    pl, x = labels(RefineConfig(kind="zncc"))
    gone = x >= w + 1  # well past the edge
    assert gone.sum() >= 20
    assert (pl.targets.visible[0][gone] == 0).all() and (pl.targets.vis_mask[0][gone] > 0).all()
    assert (pl.targets.visible[0][x < w - 12] == 1).all()
    old, x = labels(RefineConfig(kind="zncc", min_overlap=None))  # before: held at the edge, labelled visible
    assert (old.targets.visible[0][x >= w + 1] == 1).any()


def test_a_point_that_left_the_frame_is_taken_back_when_the_scene_brings_it_in():
    rng = np.random.default_rng(3)
    h, w, t = 64, 96, 20
    big = cv2.GaussianBlur(rng.uniform(0, 255, (h + 80, w + 80)).astype(np.float32), (0, 0), 1.5)
    sx = np.concatenate([np.arange(10) * 1.6, 14.4 - np.arange(10) * 1.6])  # out to the right and back
    frames = torch.tensor(np.stack([cv2.warpAffine(big, np.float32([[1, 0, -40 + s], [0, 1, -40]]), (w, h),
                                                   flags=cv2.INTER_CUBIC) for s in sx]), dtype=torch.float32)
    leaving = np.stack([np.full(4, w - 5.0), np.linspace(16, 48, 4)], -1)
    inner = rng.uniform([16, 16], [w - 30, h - 16], (10, 2))
    pts = np.concatenate([leaving, inner])
    truth = torch.tensor(pts[None] + np.stack([sx, np.zeros(t)], -1)[:, None], dtype=torch.float32)
    # the network is exact until its point leaves the frame; it sticks to the edge there, and once the point is
    # 4 px out it has lost it for good: 15 px off, beyond the search radius, from then on
    net = truth.clone()
    lost = (net[..., 0] >= w + 4).cumsum(0) > 0
    net[..., 0] = net[..., 0].clamp(max=w - 0.5)
    net[..., 1] = torch.where(lost, net[..., 1] + 15.0, net[..., 1])
    queries = torch.tensor(np.concatenate([np.zeros((len(pts), 1)), pts], 1), dtype=torch.float32)
    cfg = RefineConfig(kind="zncc")
    got, score = refine_tracks(frames[None], net[None], queries[None], cfg)
    err = (got[0] - truth).norm(dim=-1)
    far_out = truth[..., 0] >= w + 8
    assert far_out[:, :4].sum() >= 8  # the leaving points were well outside for a while
    vis = cfg.occluded(np.ones(score[0].shape, bool), score[0].numpy(), got[0].numpy(), (h, w))
    assert not vis[truth[..., 0].numpy() >= w].any()
    back = truth[..., 0] < w - 2  # in again
    assert err[-3:, :4].max() < 0.5 and vis[-3:, :4].all(), err[-3:, :4]
    assert err[back].max() < 0.5
    # moved by the network's steps instead, the chain comes back in on a wrong patch, called visible (tried by hand)
