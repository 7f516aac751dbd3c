"""Truncated back-propagation through time (trainer.tbptt_window): windows that carry the recurrent state."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from bootstap.train.feed.batch_types import Batch, SynBatch
from bootstap.train.losses import LossWeights, supervised_targets, tracking_loss
from bootstap.train.run.build import build_optimizer
from bootstap.train.state import TrainState
from bootstap.train.step import StepConfig, train_step
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import OptimConf
from bootstap.train.windows import stream_backward, window_spans
from model import TAPNext


def _model(seed=0, depth=2):
    torch.manual_seed(seed)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=depth)


def _clip(b=2, t=10, q=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    video = torch.rand(b, t, 32, 32, 3, generator=g) * 2 - 1
    qp = torch.cat([torch.randint(0, t - 2, (b, q, 1), generator=g).float(), torch.rand(b, q, 2, generator=g) * 32], -1)
    steps = torch.randn(b, t, q, 2, generator=g).cumsum(1)
    tracks = (qp[:, None, :, 1:] + steps).clamp(0, 31)
    visible = torch.rand(b, t, q, generator=g) > 0.2
    return video, qp, supervised_targets(qp, tracks, visible)


def _grads(model):
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


def test_window_spans_cover_the_clip_once():
    assert window_spans(10, 0) == [(0, 10)]
    assert window_spans(10, 16) == [(0, 10)]
    assert window_spans(10, 4) == [(0, 4), (4, 8), (8, 10)]
    assert window_spans(96, 24) == [(0, 24), (24, 48), (48, 72), (72, 96)]


@pytest.mark.parametrize("window", [3, 4, 7])
def test_the_windows_losses_add_up_to_the_whole_clips(window):
    model, w = _model(), LossWeights(per_layer=True)
    video, qp, tgt = _clip()
    with torch.no_grad():
        whole = tracking_loss(model(video, qp, return_intermediates=True), tgt, model.num_bins, model.bin_size, w)
    got = stream_backward(model, video, qp, tgt, model.num_bins, model.bin_size, w, scale=1.0, window=window)
    assert got["windows"] == len(window_spans(10, window))
    for name in ("loss", "ce", "huber", "vis_bce"):
        assert got[name] == pytest.approx(float(whole[name]), rel=1e-4, abs=1e-6), name


def test_one_window_is_the_plain_backward():
    video, qp, tgt = _clip()
    w = LossWeights(per_layer=True)
    ref = _model()
    (0.5 * tracking_loss(ref(video, qp, return_intermediates=True), tgt, ref.num_bins, ref.bin_size, w)["loss"]).backward()
    got = _model()
    stream_backward(got, video, qp, tgt, got.num_bins, got.bin_size, w, scale=0.5, window=10)
    a, b = _grads(ref), _grads(got)
    assert a.keys() == b.keys() and len(a) > 10
    for n in a:
        torch.testing.assert_close(b[n], a[n], rtol=1e-5, atol=1e-7, msg=n)


def test_the_gradient_stops_at_a_window_boundary():
    """Loss only in the second window: with windows no gradient reaches the first window's frames; whole, it does."""
    model, w = _model(), LossWeights(per_layer=False)
    video, qp, tgt = _clip(t=8)
    qp[..., 0] = 0  # every query in the first window, so the second window has targets
    tgt = supervised_targets(qp, tgt.yx, tgt.visible)
    first = torch.arange(8)[None, :, None] < 4
    tgt = dataclasses.replace(tgt, coord_mask=tgt.coord_mask * ~first, vis_mask=tgt.vis_mask * ~first)
    for window, reaches in ((4, False), (0, True)):
        v = video.clone().requires_grad_(True)
        model.zero_grad()
        stream_backward(model, v, qp, tgt, model.num_bins, model.bin_size, w, scale=1.0, window=window)
        assert v.grad[:, 4:].abs().sum() > 0
        assert (v.grad[:, :4].abs().sum() > 0) == reaches, window


def test_train_step_in_windows_matches_the_whole_clip_loss_and_counts_windows():
    video, qp, tgt = _clip(t=9)
    batch = Batch(syn=SynBatch(video=video, query_points=qp, tracks_yx=tgt.yx, visible=tgt.visible > 0,
                               weight=torch.ones(2, 6)))
    out = {}
    for window in (0, 4):
        model = _model()
        state = TrainState(model, EmaTeacher(model), build_optimizer(model, 1e-3, 0.01), torch.Generator().manual_seed(0))
        cfg = StepConfig(total_steps=3, optim=OptimConf(lr=1e-3, warmup_steps=0), num_queries=6, tbptt_window=window)
        out[window] = train_step(state, [batch], cfg)
    assert out[0]["syn/windows"] == 1 and out[4]["syn/windows"] == 3
    assert out[4]["loss"] == pytest.approx(out[0]["loss"], rel=1e-4)
    assert out[4]["grad_norm"] != pytest.approx(out[0]["grad_norm"], rel=1e-6)  # truncated: not the same gradient

