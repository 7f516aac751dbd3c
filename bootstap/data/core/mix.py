"""Mixing streams by an explicit ratio, and stacking clips into batches.

`RatioMixer` picks, at every step, which source the next item (normally a whole batch, see
`batched`) comes from. The pick is a pure function of (seed, step) and the ratio at that step,
so after `load_state_dict` the sequence of picks, and (since every source is itself resumable)
the items, continue exactly as in an uninterrupted run. The ratio may be:

* a float r, with exactly two sources: probability r for the first source (in dict order);
* a mapping name -> weight (normalised; a missing name has weight 0);
* a callable ``step -> float | mapping`` (a schedule, e.g. a curriculum from synthetic to real).

`batched(source, batch_size)` groups consecutive items of one source into numpy batches (all
clips in a batch must have equal shapes; a mismatch raises naming the field).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Iterator, Mapping

import numpy as np

from bootstap.data.core.types import Clip, ClipSource, LabeledClip, SkipLog

Ratio = float | Mapping[str, float] | Callable[[int], "float | Mapping[str, float]"]


class RatioMixer:
    """Yields ``(name, item)``; one draw per step, resumable."""

    def __init__(self, sources: Mapping[str, ClipSource], ratio: Ratio, seed: int = 0) -> None:
        if not sources:
            raise ValueError("RatioMixer needs at least one source")
        self.sources = dict(sources)
        self.names = list(self.sources)
        self.ratio, self.seed = ratio, int(seed)
        self.step = 0
        self.skips = SkipLog("mix")
        self._iters: dict[str, Iterator[Any]] = {}
        self.weights(0)  # validate early

    def weights(self, step: int) -> np.ndarray:
        """Normalised probabilities [len(sources)] at ``step``, in ``names`` order."""
        r = self.ratio(step) if callable(self.ratio) else self.ratio
        if isinstance(r, Mapping):
            unknown = set(r) - set(self.names)
            if unknown:
                raise ValueError(f"RatioMixer: ratio names unknown sources {sorted(unknown)}; sources are {self.names}")
            w = np.array([float(r.get(n, 0.0)) for n in self.names])
        else:
            if len(self.names) != 2:
                raise ValueError(f"RatioMixer: a single ratio needs exactly two sources, got {self.names}")
            r = float(r)
            if not 0.0 <= r <= 1.0:
                raise ValueError(f"RatioMixer: ratio must be in [0, 1], got {r} at step {step}")
            w = np.array([r, 1.0 - r])
        if (w < 0).any() or not np.isfinite(w).all() or w.sum() <= 0:
            raise ValueError(f"RatioMixer: weights must be finite, >= 0 and not all 0, got {w.tolist()} at step {step}")
        return w / w.sum()

    def choose(self, step: int) -> str:
        """The source drawn at ``step``: a pure function of (seed, step, ratio(step))."""
        u = np.random.default_rng([self.seed, step]).random()
        w = self.weights(step)
        # first k with cumsum > u: never a zero-weight source; u beyond a rounded-down total -> last positive
        k = int(np.searchsorted(np.cumsum(w), u, side="right"))
        if k >= len(w):
            k = int(np.flatnonzero(w > 0)[-1])
        return self.names[k]

    def _next(self, name: str) -> Any:
        if name not in self._iters:
            self._iters[name] = iter(self.sources[name])
        return next(self._iters[name])

    def __iter__(self) -> Iterator[tuple[str, Any]]:
        while True:
            name = self.choose(self.step)
            item = self._next(name)
            self.step += 1
            yield name, item

    def state_dict(self) -> dict[str, Any]:
        return {"step": self.step, "sources": {n: s.state_dict() for n, s in self.sources.items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        missing = set(self.names) - set(state.get("sources", {}))
        if missing:
            raise ValueError(f"RatioMixer: checkpoint has no state for sources {sorted(missing)}")
        self.step = int(state["step"])
        for n, s in self.sources.items():
            s.load_state_dict(state["sources"][n])
        self._iters = {}  # restart the sources' iterators from their restored state


def collate(items: list[Any]) -> dict[str, Any]:
    """Stack equal-shaped `Clip`s or `LabeledClip`s into a dict of numpy arrays (leading batch axis)."""
    if not items:
        raise ValueError("collate: empty batch")
    first = items[0]
    if all(isinstance(c, LabeledClip) for c in items):
        fields = ("video", "tracks", "occluded", "query_points")
    elif all(isinstance(c, Clip) for c in items):
        fields = ("frames", "timestamps")
    else:
        raise ValueError(f"collate: items must all be Clip or all LabeledClip, got {sorted({type(c).__name__ for c in items})}")
    out: dict[str, Any] = {}
    for f in fields:
        arrs = [getattr(c, f) for c in items]
        shapes = {a.shape for a in arrs}
        if len(shapes) != 1:
            raise ValueError(f"collate: field {f!r} has different shapes in one batch: {sorted(shapes)}")
        out[f] = np.stack(arrs)
    if isinstance(first, Clip):
        out["valid"] = np.stack([np.ones(len(c.frames), bool) if c.valid is None else c.valid for c in items])
        out["start"] = np.array([c.start for c in items], dtype=np.float64)
    out["source"] = [c.source for c in items]
    return out


@dataclasses.dataclass
class Batched:
    """A source's items grouped ``batch_size`` at a time; its state is the source's state.

    Take `state_dict` between batches (as a training loop does): a batch is assembled from
    ``batch_size`` consecutive items, so the source's position is then on a batch boundary.
    """

    source: ClipSource
    batch_size: int

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")

    @property
    def skips(self) -> SkipLog:
        return self.source.skips

    def __iter__(self) -> Iterator[dict[str, Any]]:
        it = iter(self.source)
        while True:
            yield collate([next(it) for _ in range(self.batch_size)])

    def state_dict(self) -> dict[str, Any]:
        return self.source.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.source.load_state_dict(state)


def batched(source: ClipSource, batch_size: int) -> Batched:
    """Group a source's clips into numpy batches (see `collate`)."""
    return Batched(source, batch_size)
