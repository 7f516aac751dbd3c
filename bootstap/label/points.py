"""One labeled point of a clip: the keyframes a person placed, the visibility they set, the track between.

    p = Point.new(7, frames=48, t=12, x=30.5, y=40.0)   # a click: keyframe 12
    p.keyframes[30] = (41.0, 38.5)                      # a drag on frame 30: a correction
    p.events[20] = False                                # "occluded from here" at frame 20
    p.visible()                                         # bool [T]

Positions are (x, y) pixels of the clip's frames, raster convention (pixel i spans [i, i+1)). ``track``
holds a position for every frame: the keyframes exactly, the tracker's proposal between them
(`propose.py`), or what a CVAT file said (``origin`` 'cvat:<track id>'). Visibility is the tracker's (or
the file's) per frame, overridden from each event's frame on until the next event. State: ``proposed``
(as tracked), ``corrected`` (a person moved it or set its visibility), ``accepted`` (a person says it is
right; only accepted points are written to the labeled set). Any edit after accepting makes it
``corrected`` again.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

STATES = ("proposed", "corrected", "accepted")


@dataclasses.dataclass
class Point:
    id: int
    keyframes: dict[int, tuple[float, float]]  # frame -> (x, y) placed by a person
    events: dict[int, bool]  # frame -> visible from there on (False: "occluded from here", True: "visible again")
    track: np.ndarray  # float32 [T, 2] (x, y) for every frame
    tracked_visible: np.ndarray  # bool [T]: the tracker's (or the imported file's) visibility
    accepted: bool = False
    edited: bool = False
    origin: str = "click"  # click | cvat:<track id>

    @classmethod
    def new(cls, pid: int, frames: int, t: int, x: float, y: float, origin: str = "click") -> "Point":
        track = np.tile(np.array([[x, y]], np.float32), (frames, 1))
        return cls(pid, {int(t): (float(x), float(y))}, {}, track, np.ones(frames, bool), origin=origin)

    @property
    def frames(self) -> int:
        return len(self.track)

    @property
    def state(self) -> str:
        return "accepted" if self.accepted else "corrected" if self.edited else "proposed"

    def visible(self) -> np.ndarray:
        """bool [T]: the tracked visibility with the events applied from their frames on."""
        vis = self.tracked_visible.copy()
        for t in sorted(self.events):
            vis[t:] = self.events[t]
        return vis

    def segment(self, t: int) -> tuple[int, int]:
        """[lo, hi] frames whose track depends on a keyframe at ``t``: from the keyframe before it to the one after."""
        keys = sorted(k for k in self.keyframes if k != t)
        lo = max((k for k in keys if k < t), default=0)
        hi = min((k for k in keys if k > t), default=self.frames - 1)
        return lo, hi

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "state": self.state, "origin": self.origin, "edited": self.edited,
                "keyframes": [[t, *self.keyframes[t]] for t in sorted(self.keyframes)],
                "events": [[t, self.events[t]] for t in sorted(self.events)],
                "track": self.track.astype(float).tolist(), "tracked_visible": self.tracked_visible.tolist(),
                "visible": self.visible().tolist()}

    @classmethod
    def from_json(cls, d: dict[str, Any], frames: int) -> "Point":
        """The inverse of `to_json`; ValueError naming the point when it does not fit a clip of ``frames``."""
        track = np.asarray(d["track"], np.float32).reshape(-1, 2)
        vis = np.asarray(d["tracked_visible"], bool)
        keys = {int(t): (float(x), float(y)) for t, x, y in d["keyframes"]}
        events = {int(t): bool(v) for t, v in d["events"]}
        if len(track) != frames or vis.shape != (frames,) or not keys:
            raise ValueError(f"point {d.get('id')}: {len(track)} track frames for a {frames}-frame clip, or no keyframe")
        if any(not 0 <= t < frames for t in [*keys, *events]):
            raise ValueError(f"point {d.get('id')}: a keyframe or event outside frames 0-{frames - 1}")
        return cls(int(d["id"]), keys, events, track, vis, accepted=d["state"] == "accepted",
                   edited=bool(d.get("edited", d["state"] != "proposed")), origin=str(d.get("origin", "click")))

    def copy(self) -> "Point":
        return dataclasses.replace(self, keyframes=dict(self.keyframes), events=dict(self.events),
                                   track=self.track.copy(), tracked_visible=self.tracked_visible.copy())


def from_per_frame(pid: int, track: np.ndarray, visible: np.ndarray, keyframes: list[int], origin: str,
                   accepted: bool) -> Point:
    """A point given for every frame (an imported track): the visibility becomes events at each change."""
    track = np.asarray(track, np.float32)
    visible = np.asarray(visible, bool)
    events = {0: bool(visible[0])}
    events.update({int(t): bool(visible[t]) for t in np.flatnonzero(visible[1:] != visible[:-1]) + 1})
    keys = {int(t): (float(track[t, 0]), float(track[t, 1])) for t in keyframes}
    return Point(pid, keys, events, track.copy(), visible.copy(), accepted=accepted, edited=False, origin=origin)
