"""The damaged streams of a video source: when each was found, which of its frames decode, and the clip
starts that follow from that (`video.VideoClipSource` keeps one `DamageBook`).

A stream found damaged in epoch e (-1: at its probe, e.g. a truncated file) keeps the plan it had in
epoch e, whose clips that hold a bad frame are passed over; from epoch e + 1 on its clips are cut
from its runs of good frames (`video_scan.run_starts`). Only (stream, epoch found) is state: the
scans are redone after a restore, so a resumed run plans the same clips. When readers share one
plan (fewer streams than readers: each keeps every R-th clip), a reader finds only the damage in
its own clips, so the plan never changes with what one reader found (else the readers' plans
would differ and clips be lost or doubled): bad clips are passed over, epoch after epoch; only
damage every reader sees at its probe (-1) changes the plan.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from bootstap.data.core.sampling import clip_starts, select_indices
from bootstap.data.core.types import ClipSampling
from bootstap.data.media.video_scan import VideoScan, run_starts


class DamageBook:
    def __init__(self, sampling: ClipSampling, scan_fn: Callable[[str], VideoScan]) -> None:
        self.sampling, self._scan_fn = sampling, scan_fn
        self.found: dict[str, int] = {}  # stream -> epoch its damage was found in (-1: at its probe)
        self._scans: dict[str, VideoScan] = {}  # cache, not state

    def __contains__(self, item: str) -> bool:
        return item in self.found

    def add(self, item: str, epoch: int) -> None:
        self.found.setdefault(item, epoch)  # after a restore the first finding stands

    def scan(self, item: str) -> VideoScan:
        if item not in self._scans:
            self._scans[item] = self._scan_fn(item)
        return self._scans[item]

    def reason(self, item: str) -> str:
        """The one SkipLog line of a damaged stream."""
        sc = self.scan(item)
        return f"damaged: {sc.note() or 'decode errors'}; clips are cut from the {sc.decoded} good frames"

    def _uses_runs(self, item: str, epoch: int, shared: bool) -> bool:
        found = self.found.get(item)
        return found is not None and (found == -1 or (not shared and found < epoch))

    def starts(self, item: str, timestamps: np.ndarray, epoch: int, shared: bool = False) -> list[int]:
        """Consecutive clip starts of a stream in ``epoch`` (``shared``: the plan is shared by several readers)."""
        if not self._uses_runs(item, epoch, shared):
            return clip_starts(timestamps, self.sampling)
        return run_starts(timestamps, self.scan(item).good, self.sampling)

    def random_starts(self, item: str, timestamps: np.ndarray, epoch: int, rng: np.random.Generator,
                      shared: bool = False) -> list[int]:
        """As many random starts as `starts` gives; a damaged stream's are drawn among the starts whose clip is all good."""
        n = len(self.starts(item, timestamps, epoch, shared))
        if not self._uses_runs(item, epoch, shared):
            return [select_indices(timestamps, self.sampling, rng).start for _ in range(n)]
        ok = [k for k in range(len(timestamps)) if self.clip_is_good(item, timestamps, k)]
        return [ok[int(rng.integers(0, len(ok)))] for _ in range(n)] if ok else []

    def clip_is_good(self, item: str, timestamps: np.ndarray, start: int) -> bool:
        sel = select_indices(timestamps, self.sampling, start_index=start)
        return sel is not None and bool(self.scan(item).good[sel.indices].all())

    def holds_bad(self, item: str, indices: np.ndarray) -> bool:
        return item in self.found and not bool(self.scan(item).good[indices].all())

    def state_dict(self) -> dict[str, int]:
        return dict(sorted(self.found.items()))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.found = {str(k): int(v) for k, v in state.items()}


__all__ = ["DamageBook"]
