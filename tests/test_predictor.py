"""The TAPNext -> Predictor adapter: same numbers as a hand-made model call, any video size."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from bootstap.evaluation.baselines import run_predictor
from bootstap.evaluation.labeled import evaluate_labeled
from bootstap.evaluation.predictor import model_predictor, parse_dtype
from model import TAPNext
from model.heads import tracker_certainty


def tiny_model(seed: int = 0, size=(32, 32)) -> TAPNext:
    torch.manual_seed(seed)
    return TAPNext(image_size=size, width=32, num_heads=2, lru_width=32, depth=1).eval()


def random_clip(shape, seed=0):
    rng = np.random.default_rng(seed)
    t, h, w = shape
    base = cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 1.0)
    return np.stack([np.roll(base, (i, 2 * i), axis=(0, 1)) for i in range(t)])


def random_queries(n, shape, seed=1):
    rng = np.random.default_rng(seed)
    t, h, w = shape
    times, ys, xs = rng.integers(0, t, n), rng.uniform(0, h, n), rng.uniform(0, w, n)
    return np.stack([times, xs, ys], 1).astype(np.float32)  # (t, x, y)


def manual(model, video, queries, interp):
    """Resize, scale (t,x,y) queries to model (t,y,x), call the model, flip (y,x)->(x,y) and scale back, by hand."""
    mh, mw = model.image_size
    h, w = video.shape[1:3]
    frames = np.stack([cv2.resize(f, (mw, mh), interpolation=interp) for f in video]) if (h, w) != (mh, mw) else video
    x = torch.from_numpy(frames).float()[None] / 127.5 - 1.0
    q = torch.from_numpy(np.stack([queries[:, 0], queries[:, 2] * mh / h, queries[:, 1] * mw / w], -1))[None]
    with torch.no_grad():
        tracks, logits, vis, _ = model(x, q)
    yx = tracks[0].numpy()  # [T, Q, 2]
    xy = np.stack([yx[..., 1] * w / mw, yx[..., 0] * h / mh], -1).transpose(1, 0, 2)
    return xy, (vis[0, ..., 0] > 0).numpy().T, (tracks, logits, vis)


@pytest.mark.parametrize("size, interp", [((48, 40), cv2.INTER_AREA), ((32, 32), None), ((24, 48), cv2.INTER_LINEAR),
                                          ((20, 28), cv2.INTER_LINEAR)])
def test_adapter_equals_manual_model_call(size, interp):
    model = tiny_model()
    shape = (6, *size)
    video, queries = random_clip(shape), random_queries(10, shape)
    tracks, visible = run_predictor(model_predictor(model), video, queries)
    want_xy, want_vis, _ = manual(model, video, queries, interp)
    assert tracks.shape == (10, 6, 2) and visible.shape == (10, 6)
    np.testing.assert_allclose(tracks, want_xy, rtol=0, atol=1e-4)
    np.testing.assert_array_equal(visible, want_vis)


def test_outputs_are_in_video_pixels():
    """Doubling the video size (same content after resize) doubles the tracks."""
    model = tiny_model(1)
    small = random_clip((5, 32, 32), seed=3)
    big = np.repeat(np.repeat(small, 2, axis=1), 2, axis=2)  # INTER_AREA of a 2x2 replication = original
    q = random_queries(8, (5, 32, 32))
    predict = model_predictor(model)
    t_small, v_small = predict(small, q)
    t_big, v_big = predict(big, q * np.float32([1, 2, 2]))
    np.testing.assert_allclose(t_big, 2 * t_small, atol=1e-4)
    np.testing.assert_array_equal(v_big, v_small)


def test_certainty_rule_uses_bins():
    model = tiny_model(2)
    video, queries = random_clip((6, 40, 40)), random_queries(12, (6, 40, 40))
    _, _, (tracks, logits, vis) = manual(model, video, queries, cv2.INTER_AREA)
    _, visible = model_predictor(model, use_certainty=True)(video, queries)
    bins = tracks / torch.tensor(model.bin_size)  # 32-px model, 256 bins: 8 bins per pixel
    want = (torch.sigmoid(vis) * tracker_certainty(bins, logits, 8))[0, ..., 0] > 0.5
    np.testing.assert_array_equal(visible, want.numpy().T)


def test_query_batches_mode_and_empty_queries():
    model = tiny_model(3)
    video, queries = random_clip((5, 32, 32)), random_queries(9, (5, 32, 32))
    whole = model_predictor(model)(video, queries)
    same = model_predictor(model, batch_queries=9)(video, queries)
    np.testing.assert_array_equal(whole[0], same[0])
    split = model_predictor(model, batch_queries=4)(video, queries)
    assert split[0].shape == whole[0].shape and np.isfinite(split[0]).all()
    model.train()
    model_predictor(model)(video, queries)
    assert model.training  # put back the way it was
    tracks, visible = model_predictor(model)(video, queries[:0])
    assert tracks.shape == (0, 5, 2) and visible.shape == (0, 5)
    with pytest.raises(ValueError, match="batch_queries"):
        model_predictor(model, batch_queries=0)


def test_autocast_bf16_runs_close_on_cpu():
    model = tiny_model(4)
    video, queries = random_clip((4, 32, 32)), random_queries(6, (4, 32, 32))
    ref, _ = model_predictor(model)(video, queries)
    low, _ = model_predictor(model, autocast_dtype=parse_dtype("bf16"))(video, queries)
    assert low.dtype == np.float32 and np.abs(low - ref).max() < 8.0  # a few px at worst on a random model
    with pytest.raises(ValueError, match="autocast"):
        parse_dtype("int8")


def test_labeled_evaluation_at_another_size():
    """The adapter plugs into evaluate_labeled for clips whose size is not the model's."""
    from bootstap.data.core.types import LabeledClip

    model = tiny_model(5)
    video = random_clip((6, 40, 56))
    rng = np.random.default_rng(0)
    tracks = rng.uniform([0, 0], [56, 40], size=(7, 6, 2)).astype(np.float32)
    occluded = np.zeros((7, 6), bool)
    query = np.concatenate([np.zeros((7, 1)), tracks[:, 0]], 1).astype(np.float32)  # (t, x, y)
    clip = LabeledClip(video, tracks, occluded, query, source="x")
    out = evaluate_labeled([clip], model_predictor(model), query_mode="strided")
    m = out["metrics"]
    assert 0.0 <= m["average_jaccard"] <= 1.0 and 0.0 <= m["occlusion_accuracy"] <= 1.0
    assert out["predictions"][0]["tracks"].shape == (7, 6, 2)
