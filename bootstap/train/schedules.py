"""Schedules as pure functions of the global step (values after resume equal an uninterrupted run's)."""

from __future__ import annotations

import math


def warmup_cosine(step: int, total: int, peak: float, warmup: int, final_ratio: float = 0.0) -> float:
    """Linear warmup from 0 to `peak` over `warmup` steps, then cosine to `final_ratio * peak` at `total`."""
    if warmup > 0 and step < warmup:
        return peak * (step + 1) / warmup
    span = max(1, total - warmup)
    progress = min(1.0, (step - warmup) / span)
    return peak * (final_ratio + (1 - final_ratio) * 0.5 * (1 + math.cos(math.pi * progress)))


def cosine_ramp(step: int, total: int, start: float, end: float) -> float:
    """From `start` at step 0 to `end` at `total` along a half cosine (dinov2's momentum schedule)."""
    progress = min(1.0, step / max(1, total))
    return end - (end - start) * 0.5 * (1 + math.cos(math.pi * progress))
