"""decode="motion" (model.heads.decode_near / decode_clip): each axis's mode nearest the previous point."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from model.heads import (MOTION_FINAL, MOTION_ITERS, MOTION_WINDOW, SOFT_ARGMAX_BETA, decode_clip, decode_near,
                         decode_tracks, soft_argmax, soft_argmax_near)


def _bimodal(n=128, a=30.0, b=90.0, wa=1.0, wb=1.2, width=2.0):
    """Logits whose softmax (after the head's beta) is two Gaussian bumps at bins a and b (bin centres +0.5)."""
    i = np.arange(n) + 0.5
    p = wa * np.exp(-0.5 * ((i - a) / width) ** 2) + wb * np.exp(-0.5 * ((i - b) / width) ** 2) + 1e-9
    return torch.tensor(np.log(p) / SOFT_ARGMAX_BETA, dtype=torch.float64)


def test_the_mode_nearest_the_centre_is_found_by_mean_shift():
    logits = _bimodal()
    p = np.exp(logits.numpy() * SOFT_ARGMAX_BETA)
    p /= p.sum()
    i = np.arange(128) + 0.5
    c = 36.0  # independent mean shift: MOTION_ITERS soft-argmax steps within MOTION_WINDOW bins of the estimate
    for _ in range(MOTION_ITERS):
        w = p * (np.abs(i - c) <= MOTION_WINDOW)
        c = (w * i).sum() / w.sum()
    w = p * (np.abs(np.arange(128) - np.floor(c)) <= MOTION_FINAL)  # then the official window on the mode's bin
    c = (w * i).sum() / w.sum()
    got = soft_argmax_near(logits, torch.tensor(36.0, dtype=torch.float64))
    assert got.item() == pytest.approx(c, abs=1e-9) and abs(c - 30.0) < 0.1
    assert decode_tracks(torch.cat([logits, logits])[None], 128)[0, 0].item() == pytest.approx(90.0, abs=0.1)


def test_on_the_argmaxs_mode_the_reading_is_the_official_one():
    """Once the mode is found, the last step is the official truncated soft-argmax around its bin: where that mode
    holds the argmax the two readings agree (a skewed bump, so no symmetry hides a difference), and the tail
    beyond the mean shift's window still counts, as it does officially."""
    i = np.arange(256) + 0.5
    p = np.exp(-0.5 * ((i - 100.3) / 1.5) ** 2) + 0.3 * np.exp(-0.5 * ((i - 116.0) / 1.0) ** 2) + 1e-9
    logits = torch.tensor(np.log(p) / SOFT_ARGMAX_BETA, dtype=torch.float64)
    official = soft_argmax(logits).item()
    for start in (95.0, 100.0, 106.0):
        assert soft_argmax_near(logits, torch.tensor(start, dtype=torch.float64)).item() == pytest.approx(official, abs=1e-9)
    no_final = soft_argmax_near(logits, torch.tensor(100.0, dtype=torch.float64), final=0).item()
    assert abs(no_final - official) > 0.05  # the mean shift alone misses the shoulder beyond its 12 bins


def test_a_broad_axis_does_not_jump_between_its_modes_from_frame_to_frame():
    """x is bimodal with the far mode a little stronger on every other frame: the official decoding jumps 60
    bins along x alone there; decode_clip stays on the mode the point started on."""
    y = _bimodal(a=50.0, b=50.0)  # one mode
    frames = [torch.cat([y, _bimodal(wb=1.2 if t % 2 else 0.8)]) for t in range(6)]
    logits = torch.stack(frames)[:, None]  # [T, Q=1, 128]
    official = decode_tracks(logits, 128)
    assert (official[1::2, 0, 1] - 90.0).abs().max() < 0.1 and (official[::2, 0, 1] - 30.0).abs().max() < 0.1
    query = torch.tensor([[0.0, 50.0, 30.0]], dtype=torch.float64)
    out = decode_clip(logits, official, query, 128)
    assert (out[1:, 0, 1] - 30.0).abs().max() < 0.1 and (out[1:, 0, 0] - 50.0).abs().max() < 0.1
    assert torch.equal(out[0], official[0])  # at the query frame: the network's own decoding
    assert torch.allclose(decode_near(logits[3], out[2], 128), out[3])


def test_motion_decoding_is_the_same_online_and_offline_and_leaves_the_network_alone():
    from model.tracker import Tracker
    from model.weights import load_model

    model, _ = load_model("bundled:ego-small")
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (8, 48, 64, 3), dtype=np.uint8)
    q = np.array([[0, 10, 12], [0, 40, 30], [3, 20, 20]], np.float32)
    on = Tracker(model).track(frames, q, online=True)
    off = Tracker(model).track(frames, q, online=False)
    np.testing.assert_allclose(on.tracks, off.tracks, atol=1e-3)
    axis = Tracker(model, decode="axis").track(frames, q, online=False)
    np.testing.assert_array_equal(axis.visible, off.visible)  # only the reading of the coordinates differs
    np.testing.assert_allclose(axis.tracks[:, 0], off.tracks[:, 0], atol=1e-5)  # at the query frame: the same
    np.testing.assert_allclose(axis.tracks[2, :4], off.tracks[2, :4], atol=1e-5)  # up to the late query's frame
    with pytest.raises(ValueError, match="decode must be one of axis, motion"):
        Tracker(model, decode="joint")
