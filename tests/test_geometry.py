"""One geometry (augment.affine): points through 3x3 matrices, the border rule at its boundary, and
the matrices the training batches hand to the pseudo-labels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from augment import AugmentConfig, ViewPipeline
from augment.affine import homogeneous_points, inside_view, warp_points
from bootstap.train.feed.batches import prepare_real
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels


@pytest.mark.parametrize("as_torch", [False, True])
def test_border_rule_at_the_boundary(as_torch):
    w, h = 64.0, 48.0
    below_w, below_h = np.nextafter(w, 0), np.nextafter(h, 0)
    pts = np.array([[0.0, 0.0], [below_w, below_h], [w, 10.0], [10.0, h], [-1e-9, 10.0], [np.nan, 10.0],
                    [1.0, 1.0], [w - 1.0, 10.0], [np.nextafter(w - 1.0, 0), 10.0]])
    if as_torch:
        pts = torch.from_numpy(pts)
    got = np.asarray(inside_view(pts, (48, 64)))
    np.testing.assert_array_equal(got[:6], [True, True, False, False, False, False])  # 0 <= x < W, 0 <= y < H
    np.testing.assert_array_equal(np.asarray(inside_view(pts, (48, 64), margin=1.0))[6:], [True, False, True])


def test_pseudo_label_targets_follow_the_border_rule():
    """A teacher point exactly at x = W - margin in the student view is outside (it was kept with `<=`)."""
    size, t, q = 16, 4, 8
    video = torch.zeros(1, t, size, size, 3)
    matrices = torch.eye(3).expand(1, t, 3, 3).clone()  # the student view is the teacher view

    def teacher(v, queries):
        n = queries.shape[1]
        x = torch.where(torch.arange(n) % 2 == 0, torch.tensor(size - 1.0), torch.tensor(size - 1.5))
        yx = torch.stack([torch.full((n,), 8.0), x], -1).expand(1, v.shape[1], n, 2)
        return yx, torch.zeros(1, v.shape[1], n, 2 * size), torch.full((1, v.shape[1], n, 1), 10.0)

    cfg = PseudoLabelConfig(use_certainty=False, cycle_filter=False, margin=1.0)
    pl = make_pseudo_labels(teacher, video, matrices, (size, size), q, cfg, torch.Generator().manual_seed(0))
    visible = pl.targets.visible[0]  # [T, Q]
    assert visible[:, 0::2].sum() == 0  # x = 15 = W - margin: outside
    assert pl.track_weight[0, 0::2].sum() == 0 and pl.track_weight[0, 1::2].all()
    assert visible[:, 1::2].any()  # x = 14.5: inside


def test_warp_points_is_projective_and_exact_for_affine():
    rng = np.random.default_rng(0)
    hom = np.array([[1.1, 0.2, 3.0], [-0.1, 0.9, -2.0], [1e-3, -2e-3, 1.0]])
    pts = rng.uniform(0, 50, (7, 2))
    h = np.concatenate([pts, np.ones((7, 1))], 1) @ hom.T
    np.testing.assert_allclose(warp_points(pts, hom), h[:, :2] / h[:, 2:], rtol=1e-14)
    np.testing.assert_allclose(homogeneous_points(pts, hom), h, rtol=1e-14)
    got = warp_points(torch.from_numpy(pts), torch.from_numpy(hom))
    assert isinstance(got, torch.Tensor)
    np.testing.assert_allclose(got.numpy(), h[:, :2] / h[:, 2:], rtol=1e-12)
    affine = hom.copy()
    affine[2] = [0, 0, 1]
    np.testing.assert_allclose(warp_points(pts, affine), pts @ affine[:2, :2].T + affine[:2, 2], rtol=1e-15)
    # per-frame matrices [T, 3, 3] map tracks [N, T, 2] frame by frame
    mats = np.stack([affine, hom])
    tracks = rng.uniform(0, 50, (3, 2, 2))
    np.testing.assert_allclose(warp_points(tracks, mats)[:, 1], warp_points(tracks[:, 1], hom), rtol=1e-15)


@pytest.mark.parametrize("src_size", [(96, 128), (48, 40), (32, 32)])
def test_prepare_real_teacher_to_student_matrices(src_size):
    """Teacher pixels -> source pixels (full-frame resize undone) -> student view, computed apart."""
    image_size = (32, 32)
    frames = np.random.default_rng(1).integers(0, 256, (5, *src_size, 3), dtype=np.uint8)
    cfg = AugmentConfig(out_size=image_size, rotation_deg=20.0, time_varying=True, jpeg_p=0.0)
    pipe = ViewPipeline(cfg)
    item = prepare_real(frames, image_size, pipe, np.random.default_rng(7))
    _, params = pipe(frames, np.random.default_rng(7))  # the same draw
    (h, w), (sh, sw) = image_size, src_size
    teacher_pts = np.random.default_rng(2).uniform(0, 32, (10, 5, 2))  # (x, y) teacher pixels, [N, T, 2]
    source_pts = teacher_pts * [sw / w, sh / h]
    want = np.zeros_like(teacher_pts)
    for t in range(5):
        m = params.matrices[t]
        want[:, t] = source_pts[:, t] @ m[:2, :2].T + m[:2, 2]
    assert item["matrices"].dtype == np.float32 and item["weight"] == 1.0
    np.testing.assert_allclose(warp_points(teacher_pts, item["matrices"]), want, rtol=1e-5, atol=1e-4)
    # and bit for bit what the batches computed before ViewParams.matrices_from took over
    before = params.matrices @ np.linalg.inv(np.diag([w / sw, h / sh, 1.0]))
    np.testing.assert_array_equal(item["matrices"], before.astype(np.float32))


def test_track_command_rejects_a_query_on_the_right_edge(tmp_path, capsys):
    """x = W lies past the last pixel: `bootstap track` rejects it (it accepted x <= W)."""
    from bootstap.cli import main as cli
    from bootstap.evaluation.viz import write_video
    from model import TAPNext
    from model.checkpoint import export_checkpoint

    clip = tmp_path / "clip.mp4"
    write_video(clip, np.random.default_rng(0).integers(0, 255, (3, 48, 64, 3), dtype=np.uint8), fps=10)
    torch.manual_seed(0)
    ckpt = export_checkpoint(TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1), tmp_path / "m.pt")
    common = ["--checkpoint", str(ckpt), "--out", str(tmp_path / "out")]
    assert cli(["track", str(clip), "0,64,10", *common]) == 2
    assert "outside the video" in capsys.readouterr().err
    assert cli(["track", str(clip), "0,10,48", *common]) == 2
    assert cli(["track", str(clip), "0,63.9,47.9", *common]) == 0


def test_feature_queries_see_the_original_frame(monkeypatch):
    """Feature-based teacher queries detect corners on the clip's own uint8 pixels (63 of the 256 grey
    levels came back one lower: (x / 127.5 - 1 + 1) * 127.5 truncated to uint8)."""
    import cv2

    from bootstap.train.pseudo_labels import sample_queries
    from model.frames import to_model_range

    frame = np.arange(256, dtype=np.uint8).reshape(16, 16)[..., None].repeat(3, -1)
    video = to_model_range(frame[None, None])  # [1, 1, 16, 16, 3] in [-1, 1]
    seen = []
    real = cv2.goodFeaturesToTrack
    monkeypatch.setattr(cv2, "goodFeaturesToTrack", lambda gray, **kw: (seen.append(gray.copy()), real(gray, **kw))[1])
    cfg = PseudoLabelConfig(query_sampling="features", p_first=1.0)
    sample_queries(1, 1, 4, (16, 16), cfg, torch.Generator().manual_seed(0), video)
    np.testing.assert_array_equal(seen[0], cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
