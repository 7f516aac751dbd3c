"""The records every data source yields, and the protocol every source follows.

Conventions (method.md §B): raster pixel coordinates, pixel i spans [i, i+1) with its
centre at i + 0.5. Tracks are (x, y); query points are (t, x, y) with integer t: the public
convention of `model.frames`, which alone converts to the model's (t, y, x).
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from typing import Any, Iterator, Protocol, runtime_checkable

import numpy as np

log = logging.getLogger(__name__)


@dataclasses.dataclass
class Clip:
    """An unlabeled real clip at source resolution (optionally capped by a max side)."""

    frames: np.ndarray  # uint8 [T, H, W, 3], RGB
    timestamps: np.ndarray  # float64 [T], seconds
    source: str  # file path, "file.mcap:/topic", or "shard.tar:KEY"
    start: float = 0.0  # time of the first frame, seconds
    valid: np.ndarray | None = None  # bool [T]; False marks padded frames (None = all real)

    def __post_init__(self) -> None:
        f = self.frames
        if f.ndim != 4 or f.shape[-1] != 3 or f.dtype != np.uint8:
            raise ValueError(f"{self.source}: frames must be uint8 [T,H,W,3], got {f.dtype} {f.shape}")
        if len(self.timestamps) != len(f):
            raise ValueError(f"{self.source}: {len(self.timestamps)} timestamps for {len(f)} frames")


@dataclasses.dataclass
class LabeledClip:
    """A clip with ground-truth tracks: one query per track."""

    video: np.ndarray  # uint8 [T, H, W, 3], RGB
    tracks: np.ndarray  # float32 [N, T, 2], (x, y) raster pixels of `video`
    occluded: np.ndarray  # bool [N, T]
    query_points: np.ndarray  # float32 [N, 3], (t, x, y), t integer-valued, x/y raster pixels
    source: str = ""

    def __post_init__(self) -> None:
        t = self.video.shape[0]
        n = self.tracks.shape[0]
        if self.tracks.shape != (n, t, 2) or self.occluded.shape != (n, t) or self.query_points.shape != (n, 3):
            raise ValueError(
                f"{self.source}: inconsistent shapes video {self.video.shape}, tracks {self.tracks.shape}, "
                f"occluded {self.occluded.shape}, query_points {self.query_points.shape}"
            )


@dataclasses.dataclass
class ClipSampling:
    """How fixed-length clips are cut from a longer stream."""

    length: int = 48  # frames per clip
    stride: int = 1  # take every stride-th frame (ignored when fps is set)
    fps: float | None = None  # resample to this rate from the timestamps
    pad_short: bool = False  # pad short streams by repeating the last frame (valid=False) instead of skipping
    max_side: int | None = None  # cap the longer image side (area downscale), None = source resolution
    random_start: bool = True  # random start within the stream, else consecutive non-overlapping clips

    def __post_init__(self) -> None:
        if self.length < 1:
            raise ValueError(f"ClipSampling.length must be >= 1, got {self.length}")
        if self.stride < 1:
            raise ValueError(f"ClipSampling.stride must be >= 1, got {self.stride}")
        if self.fps is not None and self.fps <= 0:
            raise ValueError(f"ClipSampling.fps must be > 0, got {self.fps}")
        if self.max_side is not None and self.max_side < 8:
            raise ValueError(f"ClipSampling.max_side must be >= 8, got {self.max_side}")


class NoUsableData(ValueError):
    """No input of a source can give a clip; the message is one line listing each input and why."""


class SkipLog:
    """Counts skipped items by reason and writes one warning line per skipped item (once per item and reason)."""

    def __init__(self, name: str = "data") -> None:
        self.name = name
        self.counts: Counter[str] = Counter()
        self.items: list[dict[str, str]] = []

    def skip(self, item: str, reason: str) -> None:
        entry = {"item": str(item), "reason": reason}
        if entry in self.items[-64:]:  # the same item for the same reason (e.g. a re-index): said already
            return
        self.counts[reason] += 1
        self.items.append(entry)
        log.warning("%s: skipped %s: %s", self.name, item, reason)

    def summary(self, limit: int = 8) -> str:
        """'item (reason); item (reason); ...' for a one-line message, with a fix for too-short inputs."""
        parts = [f"{i['item']} ({i['reason']})" for i in self.items[:limit]]
        if len(self.items) > limit:
            parts.append(f"{len(self.items) - limit} more")
        text = "; ".join(parts) or "nothing matched"
        if any(i["reason"].startswith("too short") for i in self.items):
            text += " -- lower data.clip_len or set data.pad_short=true"
        return text

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def state_dict(self) -> dict[str, Any]:
        return {"counts": dict(self.counts), "items": list(self.items)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.counts = Counter(state.get("counts", {}))
        self.items = list(state.get("items", []))


@runtime_checkable
class ClipSource(Protocol):
    """An endless, resumable stream of clips (real: `Clip`, labeled: `LabeledClip`).

    Sources repeat forever (the step budget ends training), are seeded per (rank, worker),
    and skip bad items through their `SkipLog` instead of raising. A source with no usable
    item at all raises a ValueError naming its inputs when it is first iterated.
    """

    skips: SkipLog

    def __iter__(self) -> Iterator[Any]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
