"""The student's forward and backward on one stream, whole or in windows that carry the recurrent state.

Truncated back-propagation through time (`trainer.tbptt_window`): a clip longer than the window runs as
consecutive windows; each window starts from the previous one's recurrent state (the official online
contract: `forward(video_window, state=...)`), detached, so memory is one window's activations whatever
the clip's length, and the network learns to hold tracks far past the window. The targets (the synthetic
truth, or the teacher's labels from the whole clip) are cut per window, and every window's loss is
normalised by the whole clip's mask sums, so the windows' losses add up exactly to the whole clip's loss;
only the gradient through the state at a window boundary is cut.

Each window's backward runs before the next window's forward. Under DDP/FSDP only the step's last
forward runs with gradient sync (`sync_last`), so one all-reduce per step remains.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Callable, ContextManager

import torch

from bootstap.train.losses import LossWeights, Targets, tracking_loss


def window_spans(t: int, window: int) -> list[tuple[int, int]]:
    """[(start, stop)] covering t frames in windows of `window` (0 or >= t: one span). The last may be shorter."""
    if window <= 0 or window >= t:
        return [(0, t)]
    return [(a, min(a + window, t)) for a in range(0, t, window)]


def _cut(tgt: Targets, a: int, b: int) -> Targets:
    return Targets(tgt.yx[:, a:b], tgt.visible[:, a:b], tgt.coord_mask[:, a:b], tgt.vis_mask[:, a:b])


def detach_state(state):
    """The recurrent state with every tensor cut from the graph (the window boundary of TBPTT)."""
    caches = None
    if state.hidden_state is not None:
        caches = [type(c)(*(x.detach() for x in c)) for c in state.hidden_state]
    return dataclasses.replace(state, query_points=state.query_points.detach(), hidden_state=caches)


def stream_backward(student: torch.nn.Module, video: torch.Tensor, queries: torch.Tensor, tgt: Targets,
                    num_bins, bin_size, weights: LossWeights, scale: float, window: int = 0,
                    autocast: Callable[[], ContextManager] = contextlib.nullcontext,
                    sync: Callable[[bool], ContextManager] = lambda last: contextlib.nullcontext(),
                    last_stream: bool = True) -> dict[str, float]:
    """Forward + backward of `scale` x the tracking loss of (video, queries) against tgt, in windows.

    Returns the stream's loss and its final set's terms, each the whole clip's value (a window's terms
    weighted by its share of the masks). `sync(last)` is the context a forward runs in: `last` is True for
    the step's final forward (`last_stream` and the last window)."""
    spans = window_spans(video.shape[1], window)
    coord_total = tgt.coord_mask.sum().clamp_min(1.0)
    vis_total = tgt.vis_mask.sum().clamp_min(1.0)
    denominators = (coord_total, vis_total)
    state = None
    sums: dict[str, float] = {}
    for k, (a, b) in enumerate(spans):
        with sync(last_stream and k == len(spans) - 1):
            with autocast():
                out = student(video[:, a:b], queries if state is None else None, state=state,
                              return_intermediates=weights.per_layer)
            terms = tracking_loss(out, _cut(tgt, a, b), num_bins, bin_size, weights, denominators=denominators)
            (terms["loss"] * scale).backward()
        if k < len(spans) - 1:
            state = detach_state(out[3])
        for name in ("loss", "ce", "huber", "vis_bce"):
            sums[name] = sums.get(name, 0.0) + float(terms[name].detach())
    sums["num_sets"] = float(terms["num_sets"])
    sums["windows"] = float(len(spans))
    return sums


__all__ = ["window_spans", "detach_state", "stream_backward"]
