"""Endless labeled real-texture clips for supervised training (`data.synthetic=realtex:<videos>`).

Real frames of the given videos are moved by the generator's known motions
(`real_texture.make_real_texture_clip`), so every track is exact. With ``num_layers=0`` the clips
are pure camera motion (pan, roll, zoom, perspective tilt) over real photographs: the ego-motion
domain of `experiment=pretrain_ego`.

Clip ``k`` of reader ``g`` is global index ``g + k * readers`` and seeded by
``(split, seed, index)`` like `SyntheticSource`, so readers are disjoint and resume needs only the
next index. The frame pool (evenly spaced frames of every video) is decoded once, lazily.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

from bootstap.data.labeled.real_texture import RealTextureConfig, load_frame_pool, make_real_texture_clip
from bootstap.data.labeled.synthetic import SPLITS, SyntheticSource
from bootstap.data.core.types import NoUsableData, SkipLog

_FIELDS = {f.name for f in dataclasses.fields(RealTextureConfig)}
MAX_FAILURES_IN_A_ROW = 50  # then the frames cannot give clips at all (too flat, too small)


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
            self._pool = load_frame_pool(self.videos, self.frames_per_video, self.max_side)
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


__all__ = ["RealTextureSource", "realtex_config"]
