"""The one source builder: classified inputs (`inputs.classify`) -> one resumable clip stream.

    source = build_clip_source(["videos/", "logs/run.mcap"], ClipSampling(length=24), seed=0)
    for clip in source: ...        # endless; `source.state_dict()` resumes it exactly

One source per kind of input (videos and image folders share the video source, MCAP logs and ROS
bags the recording source), alternated by
`RoundRobin` when there are several. ``one_pass=True`` (evaluation) ends each source after its first
epoch and the stream after the last one.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Iterable, Iterator, Sequence

from bootstap.data.core.inputs import by_kind, classify, classify_lenient
from bootstap.data.core.types import ClipSampling, NoUsableData, SkipLog

log = logging.getLogger(__name__)
_WARNED: set[str] = set()  # empty-folder warnings already given in this run


def forget_warnings() -> None:
    """A new run (`cli.app.run_app`) says its empty-folder warnings again, also in a long-lived process."""
    _WARNED.clear()


class RoundRobin:
    """Alternates between several clip sources (one per kind of input), resumable.

    ``one_pass``: a source leaves the rotation once it starts its second epoch; iteration stops
    when every source has left (the clips of one epoch of each, interleaved)."""

    def __init__(self, sources: list[Any], one_pass: bool = False):
        self.sources = sources
        self.one_pass = one_pass
        self.iters: list[Iterator | None] = [None] * len(sources)
        self.failed: dict[int, str] = {}
        self.turn = 0

    def __iter__(self):
        done: set[int] = set(self.failed)
        while len(done) < len(self.sources):
            i = self.turn % len(self.sources)
            self.turn += 1
            if i in done:
                continue
            if self.iters[i] is None:
                self.iters[i] = iter(self.sources[i])
            try:
                clip = next(self.iters[i], None)
            except NoUsableData as e:  # this input kind gives nothing; the others go on
                self.failed[i] = str(e)
                if len(self.failed) == len(self.sources):
                    raise NoUsableData(" | ".join(self.failed[k] for k in sorted(self.failed))) from None
                log.warning("no clip from %s; training on the other inputs", e)
                done.add(i)
                continue
            if clip is None or (self.one_pass and getattr(self.sources[i], "epoch", 0) != 0):
                if not self.one_pass and clip is None:
                    raise RuntimeError(f"source {i} ended")  # training sources are endless
                done.add(i)
                continue
            yield clip

    @property
    def skips(self) -> SkipLog:
        """The skipped items of every source, together."""
        merged = SkipLog("real")
        for s in self.sources:
            merged.counts.update(s.skips.counts)
            merged.items.extend(s.skips.items)
        return merged

    def set_step(self, step: int) -> None:
        """Passes the step to the sources that act on it (shard refresh)."""
        for s in self.sources:
            if hasattr(s, "set_step"):
                s.set_step(step)

    def state_dict(self) -> dict:
        return {"turn": self.turn, "sources": [s.state_dict() for s in self.sources]}

    def load_state_dict(self, state: dict) -> None:
        self.turn = int(state["turn"])
        for s, st in zip(self.sources, state["sources"]):
            s.load_state_dict(st)
        self.iters = [None] * len(self.sources)


def build_clip_source(specs: Iterable[str | os.PathLike], sampling: ClipSampling, *, topics: Sequence[str] | None = None,
                      seed: int = 0, rank: int = 0, world_size: int = 1, image_fps: float = 30.0,
                      one_pass: bool = False, what: str = "data.real", refresh_every: int = 0) -> Any:
    """The clip stream of the user's specs; `inputs.InputError` names a spec that matches nothing.

    One kind of input gives its source itself (its state_dict is the source's), several a `RoundRobin`.
    ``refresh_every`` > 0: the shard source keeps the specs that hold shards and re-reads them (`set_step`).
    A folder with nothing in it among other inputs is one warning, not an error."""
    specs = list(specs)
    found, empty = classify_lenient(specs, what=what)
    for e in empty:  # said once per run (DataLoader workers build the source again; `forget_warnings`)
        if str(e) not in _WARNED:
            _WARNED.add(str(e))
            log.warning("skipped %s: %s (%s); reading the other inputs", e.spec, e.reason, what)
    groups = by_kind(found)
    kw = dict(seed=seed, rank=rank, world_size=world_size)
    sources: list[Any] = []
    videos = groups.get("video", []) + groups.get("frames", [])
    if videos:
        from bootstap.data.media.video import VideoClipSource

        sources.append(VideoClipSource(sorted(videos), sampling=sampling, image_fps=image_fps, **kw))
    if "shards" in groups:
        from bootstap.data.store.shards import ShardClipSource

        shard_specs = groups["shards"]
        if refresh_every > 0:  # globs and folders are expanded again at each refresh
            empty_specs = {e.spec for e in empty}
            shard_specs = [os.fspath(s) for s in specs if os.fspath(s) not in empty_specs
                           and any(i.kind == "shards" for i in classify([s], what=what))]
        sources.append(ShardClipSource(shard_specs, sampling=sampling, refresh_every=refresh_every, **kw))
    recordings = groups.get("mcap", []) + groups.get("bag", [])  # MCAP logs and ROS bags: one source
    if recordings:
        from bootstap.data.robot.mcap_source import McapClipSource

        sources.append(McapClipSource(recordings, topics=list(topics) if topics else None, sampling=sampling, **kw))
    return sources[0] if len(sources) == 1 and not one_pass else RoundRobin(sources, one_pass=one_pass)


__all__ = ["RoundRobin", "build_clip_source"]
