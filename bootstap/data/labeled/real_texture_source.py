"""Endless labeled real-texture clips for supervised training (`data.synthetic=realtex:<videos>`).

Real frames of the given videos are moved by the generator's known motions
(`real_texture.make_real_texture_clip`), so every track is exact. With ``num_layers=0`` the clips
are pure camera motion (pan, roll, zoom, perspective tilt) over real photographs: the ego-motion
domain of `experiment=pretrain_ego`.

Clip ``k`` of reader ``g`` is global index ``g + k * readers`` and seeded by
``(split, seed, index)`` like `SyntheticSource`, so readers are disjoint and resume needs only the
next index. The frame pool (evenly spaced frames of every video, or of every camera stream of a recording or
shard set: `texture_pool`) is decoded once, lazily.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from bootstap.data.core.inputs import by_kind, classify
from bootstap.data.core.types import ClipSampling, NoUsableData, SkipLog
from bootstap.data.labeled.real_texture import RealTextureConfig, load_frame_pool, make_real_texture_clip, spaced_ranks
from bootstap.data.labeled.synthetic import SPLITS, SyntheticSource

_FIELDS = {f.name for f in dataclasses.fields(RealTextureConfig)}
MAX_FAILURES_IN_A_ROW = 50  # then the frames cannot give clips at all (too flat, too small)


def texture_pool(specs: Sequence[str], frames_per_video: int, max_side: int | None) -> tuple[list, list[int]]:
    """The frames clips are made of: (frames, stream index per frame), for any input `bootstap train` reads.

    Videos and image folders decode only their evenly spaced frames (`load_frame_pool`). MCAP logs, ROS bags and
    shards are read once, clip by clip, through the real-clip source. Each camera stream (topic, or shard key)
    holds at most ``4 * frames_per_video`` of its frames: past that, it keeps the frames nearest half as many
    evenly spaced times of the span seen so far. It gives the ``frames_per_video`` frames nearest evenly spaced
    times, its ends left out; a stream whose every frame was held gives `load_frame_pool`'s choice, by rank."""
    groups = by_kind(classify(specs, what="data.texture_videos"))
    videos = sorted(groups.pop("video", []) + groups.pop("frames", []))  # as `video_streams.discover` orders them
    frames, index = load_frame_pool(videos, frames_per_video, max_side) if videos else ([], [])
    recorded = [p for paths in groups.values() for p in paths]
    if recorded:
        for got in _stream_frames(recorded, frames_per_video, max_side):
            index += [index[-1] + 1 if index else 0] * len(got)
            frames += got
    if not frames:
        raise ValueError(f"data.texture_videos: no frame could be read from {', '.join(map(str, specs))}")
    return frames, index


def _stream_frames(paths: list[str], frames_per_video: int, max_side: int | None) -> list[list[np.ndarray]]:
    from bootstap.data.sources import build_clip_source

    cap = 4 * frames_per_video
    kept: dict[str, dict[float, np.ndarray]] = {}
    seen: dict[str, list[float]] = {}  # [first time, last time, frames] of each stream
    sampling = ClipSampling(length=16, random_start=False, pad_short=True, max_side=max_side)
    for clip in build_clip_source(paths, sampling, one_pass=True, what="data.texture_videos"):
        stream, span = kept.setdefault(clip.source, {}), seen.setdefault(clip.source, [np.inf, -np.inf, 0])
        valid = np.ones(len(clip.frames), bool) if clip.valid is None else clip.valid
        for t, frame in zip(clip.timestamps[valid], clip.frames[valid]):
            stream[float(t)] = np.ascontiguousarray(frame)
            span[:] = min(span[0], t), max(span[1], t), span[2] + 1
        if len(stream) > cap:  # thinned: the frame nearest each of cap / 2 evenly spaced times of the span seen
            keep = set(_nearest(np.array(sorted(stream)), np.linspace(span[0], span[1], cap // 2)).tolist())
            for t in [t for t in stream if t not in keep]:
                del stream[t]
    out = []
    for source in sorted(kept):
        times, (t0, t1, n) = np.array(sorted(kept[source])), seen[source]
        ranks = spaced_ranks(n, frames_per_video)
        if len(times) == n:  # every frame held: load_frame_pool's choice, by rank
            pick = times[np.unique(ranks.round().astype(int))]
        else:  # the frames held nearest the times of those ranks at a steady rate
            pick = _nearest(times, t0 + (t1 - t0) * ranks / max(n - 1, 1))
        out.append([kept[source][float(t)] for t in pick])
    return out


def _nearest(times: np.ndarray, want: np.ndarray) -> np.ndarray:
    """The distinct entries of sorted ``times`` nearest each of ``want``."""
    return np.unique(times[np.abs(times[None, :] - want[:, None]).argmin(1)])


def realtex_config(size: tuple[int, int], length: int, num_points: int, overrides: dict[str, Any]) -> RealTextureConfig:
    """`RealTextureConfig` at the model size; ``overrides`` may use generator names (height/width too)."""
    over = dict(overrides)
    h, w = over.pop("height", size[0]), over.pop("width", size[1])
    unknown = sorted(set(over) - _FIELDS)
    if unknown:
        raise ValueError(f"data.generator: {', '.join(unknown)} not a real-texture setting "
                         f"(data.synthetic=realtex:...); known: {', '.join(sorted(_FIELDS))}")
    base: dict[str, Any] = dict(size=(h, w), length=length, num_points=num_points, num_layers=0)
    base.update(over)
    return RealTextureConfig(**base)


class RealTextureSource(SyntheticSource):
    """`LabeledClip`s of real frames under known motions; state = the next local index."""

    def __init__(self, videos: Sequence[str], cfg: RealTextureConfig, seed: int = 0, rank: int = 0,
                 world_size: int = 1, worker: int = 0, num_workers: int = 1, frames_per_video: int = 24,
                 max_side: int | None = 480) -> None:
        super().__init__(cfg, seed, rank, world_size, worker, num_workers, split="train")  # type: ignore[arg-type]
        if not videos:
            raise ValueError("data.synthetic=realtex: needs at least one video")
        self.videos = list(videos)
        self.frames_per_video, self.max_side = frames_per_video, max_side
        self._pool: tuple[list, list] | None = None
        self.skips = SkipLog("realtex")

    @property
    def pool(self) -> tuple[list, list]:
        if self._pool is None:
            self._pool = texture_pool(self.videos, self.frames_per_video, self.max_side)
        return self._pool

    def __iter__(self):
        self.refresh_reader()  # a DataLoader worker's copy gets its own slot
        failed = 0
        while True:
            g = self.global_index(self.index)
            self.index += 1
            try:
                clip = self.make(g)
            except ValueError as e:  # e.g. a flat crop with no trackable point: skip that seed
                self.skips.skip(f"realtex:{g}", str(e))
                failed += 1
                if failed >= MAX_FAILURES_IN_A_ROW:
                    raise NoUsableData(f"data.texture_videos: {failed} clips in a row could not be made from "
                                       f"{', '.join(self.videos)} (last: {e})") from None
                continue
            failed = 0
            yield clip

    def make(self, global_index: int) -> Any:
        frames, groups = self.pool
        return make_real_texture_clip(frames, self.cfg, [SPLITS["train"], self.seed, global_index], groups=groups,
                                      name=f"realtex:{self.seed}:{global_index}")


__all__ = ["RealTextureSource", "realtex_config", "texture_pool"]
