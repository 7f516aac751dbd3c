"""model.frames: the one frame rule and the public <-> model point conversion, with exact numbers;
the tracker, the evaluation adapter and the training batches hand the model identical inputs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from augment import AugmentConfig, ViewPipeline
from bootstap.data.core.types import LabeledClip
from bootstap.evaluation.predictor import model_predictor
from bootstap.train.feed.batches import prepare_real, prepare_syn
from model import TAPNext
from model.frames import (
    from_model_range,
    model_frames,
    queries_from_model,
    queries_to_model,
    resize_frames,
    to_model_range,
    tracks_from_model,
    tracks_to_model,
)
from model.tracker import Tracker


def test_raster_scaling_exact_at_corner_pixels():
    size, model_size = (512, 1024), (256, 256)  # (H, W): x halves by 4, y by 2
    q = np.float32([[0, 0.5, 0.5], [3, 1023.5, 0.5], [7, 1024.0, 512.0], [1, 0.0, 0.0]])  # (t, x, y)
    want = np.float32([[0, 0.25, 0.125], [3, 0.25, 255.875], [7, 256.0, 256.0], [1, 0.0, 0.0]])  # (t, y, x)
    np.testing.assert_array_equal(queries_to_model(q, size, model_size), want)
    # model bin centres (y, x) = (0.5, 255.5) -> (x, y) = (1022, 1): raster scaling, no half-pixel terms
    np.testing.assert_array_equal(tracks_from_model(np.float32([[0.5, 255.5]]), size, model_size), [[1022.0, 1.0]])
    np.testing.assert_array_equal(tracks_to_model(np.float32([[1024.0, 512.0]]), size, model_size), [[256.0, 256.0]])


def test_round_trip_public_model_public():
    rng = np.random.default_rng(0)
    for size, model_size in [((48, 80), (32, 32)), ((256, 256), (256, 256)), ((20, 28), (64, 48))]:
        h, w = size
        q = np.stack([rng.integers(0, 9, 50), rng.uniform(0, w, 50), rng.uniform(0, h, 50)], 1).astype(np.float32)
        m = queries_to_model(q, size, model_size)
        assert m.dtype == np.float32 and m.shape == (50, 3)
        np.testing.assert_array_equal(m[:, 0], q[:, 0])
        np.testing.assert_allclose(m[:, 1:], q[:, [2, 1]] * np.float32(model_size) / np.float32(size), rtol=1e-6)
        back = queries_from_model(m, size, model_size)
        np.testing.assert_allclose(back, q, rtol=1e-6, atol=1e-5)
        if size == model_size:  # the identity is exact
            np.testing.assert_array_equal(back, q)
        tracks = rng.uniform(0, min(size), (5, 7, 2)).astype(np.float32)
        np.testing.assert_allclose(tracks_from_model(tracks_to_model(tracks, size, model_size), size, model_size),
                                   tracks, rtol=1e-6, atol=1e-5)


def test_resize_and_range_rules():
    rng = np.random.default_rng(1)
    video = rng.integers(0, 256, (2, 48, 40, 3), dtype=np.uint8)
    np.testing.assert_array_equal(resize_frames(video, (24, 20))[0], cv2.resize(video[0], (20, 24),
                                                                                 interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(resize_frames(video, (24, 80))[1], cv2.resize(video[1], (80, 24),
                                                                                 interpolation=cv2.INTER_LINEAR))
    assert resize_frames(video, (48, 40)) is video
    x = to_model_range(np.uint8([0, 127, 255]))
    assert x.dtype == torch.float32 and x.tolist() == [-1.0, float(np.float32(127) / np.float32(127.5) - 1), 1.0]
    levels = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(from_model_range(to_model_range(levels)), levels)  # exact way back
    with pytest.raises(ValueError, match="uint8"):
        model_frames(video.astype(np.float32), (32, 32))


class Spy:
    """Records what a TAPNext's forward receives (video, queries)."""

    def __init__(self, model: TAPNext) -> None:
        self.calls: list[tuple[torch.Tensor, torch.Tensor | None]] = []
        model.register_forward_pre_hook(lambda m, args: self.calls.append((args[0].clone(), args[1])))


@pytest.mark.parametrize("size", [(48, 40), (20, 28), (32, 32)])
def test_tracker_predictor_and_batches_prepare_identical_inputs(size):
    torch.manual_seed(0)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1).eval()
    spy = Spy(model)
    rng = np.random.default_rng(2)
    t, (h, w) = 5, size
    video = rng.integers(0, 256, (t, h, w, 3), dtype=np.uint8)
    tracks = rng.uniform(0, min(h, w), (6, t, 2)).astype(np.float32)
    queries = np.concatenate([np.zeros((6, 1)), tracks[:, 0]], 1).astype(np.float32)  # (t, x, y)

    model_predictor(model)(video, queries)
    Tracker(model).track(video, queries, online=False)
    Tracker(model).track(iter(video), queries, online=True)
    (pred_video, pred_q), (off_video, off_q), *online = spy.calls
    assert torch.equal(pred_video, off_video) and torch.equal(pred_q, off_q)
    assert torch.equal(torch.cat([v for v, _ in online], 1), off_video)  # frame by frame, same pixels
    assert torch.equal(online[0][1], off_q)

    syn = prepare_syn(LabeledClip(video, tracks, np.zeros((6, t), bool), queries), (32, 32), 6)
    assert torch.equal(to_model_range(syn["video"][None]), pred_video)
    assert torch.equal(torch.from_numpy(syn["query_points"])[None], pred_q)
    np.testing.assert_array_equal(syn["tracks_yx"], tracks_to_model(tracks, size, (32, 32)).transpose(1, 0, 2))
    pipe = ViewPipeline(AugmentConfig(out_size=(32, 32)))
    real = prepare_real(video, (32, 32), pipe, np.random.default_rng(0))
    assert torch.equal(to_model_range(real["teacher"][None]), pred_video)
