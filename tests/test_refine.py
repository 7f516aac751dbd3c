"""Full-resolution refinement (model.refine): exact recovery of known motion, the score's meaning, batching,
online == offline, and the pseudo-labels and training batches that use it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from model.refine import (RefineConfig, ZnccChain, pad_views, refine_model_tracks, refine_size, refine_tracks, smooth,
                          refine_view, to_gray)

ZNCC = RefineConfig(kind="zncc")


def moving_clip(t=12, size=(96, 128), q=16, seed=0, gain=True, step=1.5):
    """A blurred-noise texture translated by known sub-pixel steps (with gain and offset drift):
    frames [T, H, W] float, queries [Q, 3] (t=0, x, y), true tracks [T, Q, 2] (x, y)."""
    rng = np.random.default_rng(seed)
    h, w = size
    big = cv2.GaussianBlur(rng.uniform(0, 255, (h + 80, w + 80)).astype(np.float32), (0, 0), 2.0)
    shifts = np.concatenate([[[0, 0]], np.cumsum(rng.normal(0, step, (t - 1, 2)), 0)])
    frames = []
    for i in range(t):
        m = np.float32([[1, 0, -shifts[i, 0] - 40], [0, 1, -shifts[i, 1] - 40]])
        f = cv2.warpAffine(big, m, (w, h), flags=cv2.INTER_CUBIC)
        frames.append(f * (1 + 0.6 * i / t) + 12 * i if gain else f)
    pts = rng.uniform([24, 24], [w - 24, h - 24], (q, 2))
    truth = pts[None] - shifts[:, None]  # a point of the texture moves against the window's shift
    queries = np.concatenate([np.zeros((q, 1)), pts], 1)
    return (torch.tensor(np.stack(frames), dtype=torch.float32), torch.tensor(queries, dtype=torch.float32),
            torch.tensor(truth, dtype=torch.float32))


def noisy(truth, sigma=3.0, seed=1):
    return truth + torch.tensor(np.random.default_rng(seed).normal(0, sigma, truth.shape), dtype=torch.float32)


def test_known_sub_pixel_motion_is_recovered_under_gain_and_offset_drift():
    frames, queries, truth = moving_clip()
    net = noisy(truth)  # the network's tracks: 3 px off
    out, score = refine_tracks(frames[None], net[None], queries[None], ZNCC)
    err = (out[0] - truth).norm(dim=-1)[1:]
    assert (net - truth).norm(dim=-1)[1:].median() > 2.5
    assert err.median() < 0.1 and err.max() < 0.3, (err.median(), err.max())
    assert score[0, 1:].min() > 0.95 and torch.equal(score[0, 0], torch.ones(16))
    assert torch.equal(out[0, 0], queries[:, 1:])  # the query frame: the query point itself


def test_the_lucas_kanade_step_is_finer_than_the_parabola_alone():
    frames, queries, truth = moving_clip(seed=3)
    net = noisy(truth)
    errs = {}
    for iters in (0, 2):
        out, _ = refine_tracks(frames[None], net[None], queries[None], RefineConfig(kind="zncc", lk_iters=iters))
        errs[iters] = (out[0] - truth).norm(dim=-1)[1:].median().item()
    assert errs[2] < errs[0] * 0.8, errs


def test_a_weak_match_keeps_the_network_point():
    frames, queries, truth = moving_clip()
    frames[5] = torch.tensor(np.random.default_rng(9).uniform(0, 255, frames[5].shape), dtype=torch.float32)
    net = noisy(truth)
    out, score = refine_tracks(frames[None], net[None], queries[None], ZNCC)
    assert (score[0, 5] < 0.5).all()
    assert torch.equal(out[0, 5], net[5])  # exactly the network's point
    assert (out[0, 6:] - truth[6:]).norm(dim=-1).median() < 0.2  # the chain goes on from the network's motion


def test_queries_at_a_later_frame_are_refined_backwards():
    frames, queries, truth = moving_clip()
    t_q = 7
    q = torch.cat([torch.full((16, 1), float(t_q)), truth[t_q]], 1)
    out, score = refine_tracks(frames[None], noisy(truth)[None], q[None], ZNCC)
    err = (out[0] - truth).norm(dim=-1)
    assert err[:t_q].median() < 0.15 and err[t_q + 1:].median() < 0.15
    assert torch.allclose(out[0, t_q], truth[t_q])


def test_zncc_ignores_gain_and_offset():
    frames, queries, truth = moving_clip(gain=False)
    net = noisy(truth)
    a, sa = refine_tracks(frames[None], net[None], queries[None], ZNCC)
    b, sb = refine_tracks(frames[None] * 0.4 + 60, net[None], queries[None], ZNCC)
    assert torch.allclose(a, b, atol=0.02) and torch.allclose(sa, sb, atol=1e-4)  # float32 sums: sub-0.02 px


def test_a_padded_batch_of_clips_of_two_sizes_equals_each_clip_alone():
    f1, q1, t1 = moving_clip(size=(96, 128), seed=0, gain=False)  # uint8 below: no saturation
    f2, q2, t2 = moving_clip(size=(80, 100), seed=1, gain=False)
    u1 = np.clip(f1.numpy(), 0, 255).astype(np.uint8)
    u2 = np.clip(f2.numpy(), 0, 255).astype(np.uint8)
    frames, hw = pad_views([u1, u2])
    assert frames.shape == (2, 12, 96, 128) and hw.tolist() == [[96, 128], [80, 100]]
    n1, n2 = noisy(t1), noisy(t2, seed=2)
    both, s = refine_tracks(frames.float(), torch.stack([n1, n2]), torch.stack([q1, q2]), ZNCC, valid_hw=hw)
    alone1, s1 = refine_tracks(torch.from_numpy(u1).float()[None], n1[None], q1[None], ZNCC)
    alone2, s2 = refine_tracks(torch.from_numpy(u2).float()[None], n2[None], q2[None], ZNCC)
    # the smoothed frames are the same to the bit (tests/test_refine_smooth.py); the batch's float32 sums differ in
    # the last digits, which the sub-pixel fit on smoothed (flatter) patches can carry to ~1e-3 px
    assert torch.allclose(both[0], alone1[0], atol=5e-3) and torch.allclose(both[1], alone2[0], atol=5e-3)
    assert torch.allclose(s[0], s1[0], atol=1e-4) and torch.allclose(s[1], s2[0], atol=1e-4)
    assert s.min() > 0.9


def test_online_chain_with_a_query_added_mid_stream_equals_offline():
    frames, queries, truth = moving_clip()
    net = noisy(truth)
    later = torch.cat([torch.full((4, 1), 5.0), truth[5, :4]], 1)
    all_q = torch.cat([queries, later])
    all_net = torch.cat([net, net[:, :4]], 1)
    offline, off_score = refine_tracks(frames[None], all_net[None], all_q[None], ZNCC)
    frames = smooth(frames, ZNCC.smooth)  # the chain reads the frames refine_tracks smooths first
    chain = ZnccChain(ZNCC, 1, 16)
    chain.start(frames[:1], queries[None, :, 1:], torch.ones(1, 16, dtype=torch.bool), net=net[None, 0])
    rows = [queries[:, 1:]]
    for i in range(1, 12):
        if i == 5:
            chain.extend(frames[5:6], later[None, :, 1:])
            pts, _ = chain.step(frames[i:i + 1], all_net[None, i, :16 + 4],
                                torch.tensor([[True] * 16 + [False] * 4]))
            pts[0, 16:] = later[:, 1:]
        else:
            pts, _ = chain.step(frames[i:i + 1], all_net[None, i, :chain.last.shape[1]])
        rows.append(pts[0, :16])
        if i >= 5:
            assert torch.allclose(pts[0, 16:], offline[0, i, 16:], atol=1e-4)
    assert torch.allclose(torch.stack(rows), offline[0, :, :16], atol=1e-4)


def test_model_pixel_tracks_round_trip_through_the_refinement_frames():
    """(y, x) model pixels of a 32² model, refined on frames 4x the size, come back in model pixels."""
    frames, queries, truth = moving_clip(size=(128, 128))
    model_hw = (32, 32)
    yx_model = (noisy(truth, 2.0) / 4).flip(-1)
    q_model = torch.cat([queries[:, :1], queries[:, 1:].flip(-1) / 4], 1)
    out, score = refine_model_tracks(frames[None], torch.tensor([[128, 128]]), yx_model[None], q_model[None],
                                     model_hw, ZNCC)
    err = (out[0].flip(-1) * 4 - truth).norm(dim=-1)[1:]
    assert err.median() < 0.15


def test_refine_view_size_is_capped_by_the_source():
    assert refine_size((240, 320), 256) == (192, 256)
    assert refine_size((100, 50), 256) == (100, 50)  # never above the source
    v = refine_view(np.full((3, 240, 320, 3), 200, np.uint8), 256)
    assert v.shape == (3, 192, 256) and v.dtype == np.uint8 and (v == 200).all()
    rgb = np.zeros((1, 2, 2, 3), np.uint8)
    rgb[..., 1] = 100
    assert to_gray(rgb)[0, 0, 0].item() == pytest.approx(58.7)


@pytest.mark.parametrize("kw, msg", [({"kind": "nccz"}, "refine.kind must be one of none, zncc, got 'nccz'"),
                                     ({"template": 20}, "refine.template must be odd"),
                                     ({"radius": 0}, "refine.radius must be >= 1")])
def test_bad_settings_name_the_key(kw, msg):
    with pytest.raises(ValueError, match=msg):
        RefineConfig(**kw)


def test_the_choices_a_tracker_and_an_evaluation_take():
    from model.refine import as_config

    assert as_config(None).enabled is False and as_config("zncc") == RefineConfig(kind="zncc")
    assert as_config("zncc+lk") == RefineConfig(kind="zncc", candidates="lk")
    with pytest.raises(ValueError, match="refine must be one of none, zncc, zncc\\+lk, got 'lk'"):
        as_config("lk")


# ----------------------------------------------------------------------------- pseudo-labels and batches
def _clip_teacher(truth_model_yx, sigma, seed=0):
    """A confident teacher whose tracks are the truth (model px) plus noise, whatever the queries."""
    err = torch.tensor(np.random.default_rng(seed).normal(0, sigma, truth_model_yx.shape), dtype=torch.float32)

    def teacher(video, queries):
        t, q = video.shape[1], queries.shape[1]
        yx = (truth_model_yx + err)[None, :t, :q]
        return yx, torch.zeros(1, t, q, 64), torch.full((1, t, q, 1), 10.0)

    return teacher


def test_pseudo_labels_are_refined_on_the_full_resolution_frames_and_filtered_by_score():
    from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels

    frames, _, truth = moving_clip(size=(128, 128), q=16, t=8, gain=False)
    frames[6] = torch.tensor(np.random.default_rng(5).uniform(0, 255, frames[6].shape), dtype=torch.float32)
    size = 32  # the model's frames: a quarter of the refinement's

    def dense_truth(queries):  # the texture's motion is a translation: every point moves with the same shift
        shift = (truth - truth[:1])  # [T, Q, 2] (x, y) refine px; all columns equal
        return shift[:, :1].flip(-1) / 4  # (y, x) model px

    captured = {}

    def teacher(video, queries):
        t, q = video.shape[1], queries.shape[1]
        yx = queries[:, None, :, 1:] + dense_truth(queries)[None, :t]
        if "err" not in captured:
            captured["err"] = torch.tensor(np.random.default_rng(0).normal(0, 0.75, yx.shape), dtype=torch.float32)
        yx = yx + captured["err"] * (torch.arange(t) > 0)[None, :, None, None]
        return yx, torch.zeros(1, t, q, 64), torch.full((1, t, q, 1), 10.0)

    video = torch.zeros(1, 8, size, size, 3)
    mats = torch.eye(3).expand(1, 8, 3, 3).clone()
    gray = torch.from_numpy(np.clip(frames.numpy(), 0, 255).astype(np.uint8))[None]
    hw = torch.tensor([[128, 128]])
    cfg = PseudoLabelConfig(use_certainty=False, cycle_filter=False, p_first=1.0, p_same_query=1.0, margin=2.0,
                            refine=RefineConfig(kind="zncc"), frame_min_score=0.7, track_min_score=0.0)
    pl = make_pseudo_labels(teacher, video, mats, (size, size), 16, cfg, torch.Generator().manual_seed(0),
                            refine_frames=gray, refine_hw=hw)
    q = pl.query_points[0]
    exact = q[None, :, 1:] + dense_truth(q)  # student view = teacher view
    raw_err = (pl.raw_yx[0] - exact).norm(dim=-1) * 4  # refine px
    ref_err = (pl.targets.yx[0] - exact).norm(dim=-1) * 4
    sup = pl.targets.coord_mask[0] > 0
    assert raw_err[1:].median() > 2.0 and ref_err[sup].median() < 0.2, (raw_err[1:].median(), ref_err[sup].median())
    assert not sup[6].any() and sup[7].any()  # the noise frame supervises nothing, the chain goes on
    assert (pl.score[0, 6] < 0.7).all() and pl.stats["refine_good_rate"] < 1.0
    off = make_pseudo_labels(teacher, video, mats, (size, size), 16, dataclasses_replace(cfg, score_filter=False),
                             torch.Generator().manual_seed(0), refine_frames=gray, refine_hw=hw)
    assert off.targets.coord_mask[0, 6].sum() > 0  # no_score_filter supervises it
    with pytest.raises(ValueError, match="pseudo_label.refine.kind=zncc needs the full-resolution frames"):
        make_pseudo_labels(teacher, video, mats, (size, size), 16, cfg, torch.Generator().manual_seed(0))


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_real_batches_carry_the_clean_frames_and_draw_nothing_else():
    from augment import AugmentConfig
    from bootstap.train.feed.batches import BatchMaker
    from bootstap.train.train_config import DataConf

    d = DataConf(real=[], clip_len=4, num_queries=8)
    plain = BatchMaker(d, AugmentConfig(), (32, 32), 2, 0, seed=3)
    refined = BatchMaker(d, AugmentConfig(), (32, 32), 2, 0, seed=3, refine_side=256)
    a, b = plain.next_batch().real, refined.next_batch().real
    assert a.refine_frames is None and torch.equal(a.teacher_video, b.teacher_video)
    assert torch.equal(a.student_video, b.student_video)  # the same draws: refinement frames take none
    src = refined.last_clips
    assert b.refine_frames.dtype == torch.uint8 and b.refine_frames.shape == (2, 4, 64, 64)  # the 64² source
    assert b.refine_hw.tolist() == [[64, 64], [64, 64]] and src
    again = BatchMaker(d, AugmentConfig(), (32, 32), 2, 0, seed=3, refine_side=48)
    assert again.next_batch().real.refine_frames.shape == (2, 4, 48, 48)


def test_window_pixels_read_by_index_and_flat_bilinear_samples_equal_grid_sample():
    from model.refine.zncc import _bilinear, _grid, _Padded, _pixels, _sample

    frames = torch.rand(2, 20, 30) * 255
    centres = torch.tensor([[[0.5, 0.5], [29.5, 19.5], [10.5, 7.5]], [[3.5, 18.5], [15.5, 2.5], [-2.5, 21.5]]])
    off = _grid(7, None)
    bi = torch.tensor([0, 0, 0, 1, 1, 1])
    padded = _Padded(frames, 10)
    ref = _sample(frames, centres, off).reshape(6, -1)
    assert torch.allclose(_pixels(padded, bi, centres.reshape(6, 2), off, 3), ref, atol=1e-4)
    sub = centres + torch.tensor([0.37, -0.81])  # off pixel centres, past the borders too
    assert torch.allclose(_bilinear(padded, bi, sub.reshape(6, 2), 7), _sample(frames, sub, off).reshape(6, -1),
                          atol=1e-3)


def test_window_sums_by_band_matrices_equal_direct_sums():
    from model.refine.zncc import _band, _box_sums

    x = torch.rand(3, 9, 9, dtype=torch.float64)
    direct = torch.stack([torch.stack([x[:, i:i + 4, j:j + 4].sum((-1, -2)) for j in range(6)], -1) for i in range(6)], -2)
    assert torch.allclose(_box_sums(x, _band(9, 4, None).double()), direct)


# ----------------------------------------------------------------------------- users' tracker
@pytest.fixture(scope="module")
def small_model():
    from model.weights import load_model

    model, _ = load_model("bundled:ego-small")
    return model


def _rgb(frames):
    return np.repeat(np.clip(frames.numpy(), 0, 255).astype(np.uint8)[..., None], 3, -1)


def test_tracker_refines_offline_and_online_alike_and_as_the_readme_post_step(small_model):
    from model.refine import Refiner
    from model.tracker import Tracker

    frames, queries, truth = moving_clip(size=(96, 128), t=10, gain=False)
    rgb = _rgb(frames)
    q = queries.numpy().copy()
    q[:4, 0], q[:4, 1:] = 3, truth[3, :4].numpy()  # four queries at a later frame
    tr = Tracker(small_model, refine="zncc")
    off, on = tr.track(rgb, q, online=False), tr.track(rgb, q, online=True)
    assert off.score.shape == (16, 10) and on.score.shape == (16, 10)
    np.testing.assert_allclose(on.tracks[4:], off.tracks[4:], atol=1e-3)  # from each query's frame on
    np.testing.assert_allclose(on.tracks[:4, 3:], off.tracks[:4, 3:], atol=1e-3)
    assert np.isnan(on.score[:4, :3]).all() and (on.score[:4, 3] == 1).all()  # online is causal
    err = np.linalg.norm(off.tracks - truth.numpy().transpose(1, 0, 2), axis=-1)
    plain = Tracker(small_model).track(rgb, q, online=True)
    assert np.median(err[4:, 1:]) < 0.2 < np.median(np.linalg.norm(plain.tracks - truth.numpy().transpose(1, 0, 2), axis=-1))
    post = Refiner(tr.refiner.cfg).session()  # the README's ONNX post-step, on the network's own points
    ids = np.arange(16)
    post.add(ids, q)
    for t in range(10):
        xy, score = post.step(t, rgb[t], ids, plain.tracks[:, t])
        np.testing.assert_allclose(xy, on.tracks[:, t], atol=1e-4)


def test_an_online_session_refines_queries_added_mid_stream_and_forgets_removed_ones(small_model):
    from model.tracker import Tracker

    frames, queries, truth = moving_clip(size=(96, 128), t=10, gain=False)
    rgb = _rgb(frames)
    s = Tracker(small_model, refine="zncc").session(queries.numpy()[:8])
    for t in range(10):
        if t == 5:
            new = s.add_queries(np.concatenate([[[5.0]] * 4, truth[5, 8:12].numpy()], 1))
            s.remove_queries([0, 1])
        out = s.step(rgb[t])
        if t == 5:
            k = np.searchsorted(out.ids, new)
            np.testing.assert_allclose(out.tracks[k], truth[5, 8:12].numpy(), atol=1e-5)
            assert (out.score[k] == 1).all()
    k = np.searchsorted(out.ids, new)
    assert list(out.ids) == [2, 3, 4, 5, 6, 7, 8, 9, 10, 11]
    assert np.linalg.norm(out.tracks[k] - truth[9, 8:12].numpy(), axis=-1).max() < 0.3


def test_lucas_kanade_is_taken_as_a_candidate_where_it_matches_the_template_better():
    from model.refine.choice import choose_lk, lk_tracks, template_scores

    frames, queries, truth = moving_clip(size=(96, 128), t=8, gain=False)
    g8 = torch.from_numpy(np.clip(frames.numpy(), 0, 255).astype(np.uint8))
    lk = lk_tracks(g8.numpy(), queries.numpy())
    assert np.linalg.norm(lk - truth.numpy(), axis=-1).max() < 0.3  # LK alone is exact on clean translation
    s = template_scores(g8.float()[None], truth[None], queries[None], 21)
    assert s.shape == (1, 8, 16) and s.min() > 0.95
    wrong = truth.clone()
    wrong[3:, :8] += 6.0  # a refined chain that went wrong for half the tracks from frame 3
    low = template_scores(g8.float()[None], wrong[None], queries[None], 21)
    out, score, take = choose_lk(g8.float()[None], wrong[None], low, queries[None], 21)
    assert take[0, 3:, :8].all() and not take[0, :1].any()  # LK where better; never at or before the query frame
    assert (out[0] - truth).norm(dim=-1).max() < 0.3


def test_the_lucas_kanade_candidate_runs_offline_and_says_so_online(small_model):
    from model.refine import RefineConfig
    from model.tracker import Tracker

    frames, queries, truth = moving_clip(size=(96, 128), t=8, gain=False)
    tr = Tracker(small_model, refine=RefineConfig(kind="zncc", candidates="lk"))
    out = tr.track(_rgb(frames), queries.numpy(), online=False)
    assert np.median(np.linalg.norm(out.tracks - truth.numpy().transpose(1, 0, 2), axis=-1)[:, 1:]) < 0.2
    with pytest.raises(ValueError, match="refine.candidates='lk' runs offline only"):
        tr.track(_rgb(frames), queries.numpy(), online=True)


def test_the_forward_backward_check_measures_a_tracks_drift():
    """Exact tracks come back where they began; a track drifting 0.8 px a frame off the texture comes back
    (the chain from its last point, run back guided by it) as far from its start as it drifted."""
    from model.refine import forward_backward

    frames, queries, truth = moving_clip(t=12, q=8, gain=True)
    yx = truth.flip(-1)[None]  # (y, x) [1, T, Q, 2]; model px = refine px here
    hw = torch.tensor([[96, 128]])
    last = torch.full((1, 8), 11)
    exact = forward_backward(frames[None], hw, yx, last, (96, 128), ZNCC)[0]
    assert exact.max() < 0.3, exact.max()
    drift = torch.zeros_like(yx)
    drift[..., 1] = 0.8 * torch.arange(12.0)[:, None]  # x drifts 0.8 px per frame
    fb = forward_backward(frames[None], hw, yx + drift, last, (96, 128), ZNCC)[0]
    assert torch.equal(fb[11], torch.zeros(8))
    torch.testing.assert_close(fb[0], torch.full((8,), 8.8), atol=0.4, rtol=0)
    torch.testing.assert_close(fb[6], torch.full((8,), 0.8 * 5), atol=0.4, rtol=0)


def test_pseudo_labels_with_the_forward_backward_check_drop_a_drifted_track():
    from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels

    frames, _, truth = moving_clip(size=(128, 128), q=4, t=10, gain=False)
    shift = (truth - truth[:1])[:, :1].flip(-1)  # [T, 1, 2] (y, x) refine px: the texture's translation
    gray = torch.from_numpy(np.clip(frames.numpy(), 0, 255).astype(np.uint8))[None]

    def teacher(video, queries):  # exact, but track 0 slides 1 px a frame: the refinement follows it (a look-alike)
        t, q = video.shape[1], queries.shape[1]
        yx = queries[:, None, :, 1:] + shift[None, :t]
        return yx, torch.zeros(1, t, q, 256), torch.full((1, t, q, 1), 10.0)

    base = PseudoLabelConfig(use_certainty=False, cycle_filter=False, p_first=1.0, p_same_query=1.0, margin=2.0,
                             refine=RefineConfig(kind="zncc"))
    import bootstap.train.pseudo_labels as pl_mod

    real_refine = pl_mod.refine_model_tracks

    def sliding_refine(*args):  # the refinement's output with track 0 drifting 1.2 px a frame along x
        out, score = real_refine(*args)
        out = out.clone()
        out[0, :, 0, 1] += 1.2 * torch.arange(out.shape[1], dtype=out.dtype)
        return out, score

    pl_mod.refine_model_tracks = sliding_refine
    try:
        res = {}
        for fb in (0.0, 4.0):
            cfg = dataclasses_replace(base, fb_max=fb)
            res[fb] = make_pseudo_labels(teacher, torch.zeros(1, 10, 128, 128, 3), torch.eye(3).expand(1, 10, 3, 3).clone(),
                                         (128, 128), 4, cfg, torch.Generator().manual_seed(0), refine_frames=gray,
                                         refine_hw=torch.tensor([[128, 128]]))
    finally:
        pl_mod.refine_model_tracks = real_refine
    sup0, sup4 = res[0.0].targets.coord_mask[0] > 0, res[4.0].targets.coord_mask[0] > 0
    assert sup0[1:, 0].all() and not sup4[1:, 0].any()  # 10.8 px back at its query frame: every frame dropped
    assert torch.equal(sup4[:, 1:], sup0[:, 1:])  # the exact tracks keep every frame
    assert (res[4.0].score[0, 1:, 0] < res[0.0].score[0, 1:, 0] - 2).all()  # confidence: score - fb / fb_max
    assert res[4.0].stats["refine_fb_px"] > 0
    with pytest.raises(ValueError, match="pseudo_label.fb_max must be >= 0"):
        PseudoLabelConfig(fb_max=-1)
