"""One camera topic of one recording (MCAP or ROS bag) as a video: `bootstap track LOG --topic T` reads it here.

    with McapTopic("run1.mcap", "/camera/image_raw") as cam:   # topic None: the file's only camera topic
        cam.frames, cam.width, cam.height, cam.fps                # known before any image is decoded
        video, times = cam.read(max_frames=None)                  # uint8 [T, H, W, 3], per-frame timestamps

Frames come in the stream's time order (`mcap_reader`: the capture stamp when it is sane, else
publish or log time; duplicate stamps dropped), so frame index t of a query is the t-th frame of
that order. `times` holds, per frame, `log_time_ns` (when the recorder logged it: the clock every
topic of the file shares, for joining tracks with the robot's other topics), `publish_time_ns`, and
`stamp_ns` (header.stamp / foxglove timestamp; 0 where a message has none), all int64 ns.
Every failure is a ValueError with one line naming the file (no such topic, several camera
topics and none chosen, depth or undecodable topic). A topic whose frame size changes is tracked up to
the first change (`frame_sizes.py`: cut, not resize; `frames` counts that segment), with a note saying
at which frame and time it changed; for video packets, whose size shows only once decoded, the cut is
made where the decoded size first differs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from bootstap.data.robot.frame_sizes import describe as describe_changes, segments, size_changes
from bootstap.data.robot.mcap_reader import StreamIndex, build_indexes, discover, match_topics, read_frames
from bootstap.data.robot.mcap_video import leading_loss
from bootstap.data.robot.recording import open_recording
from bootstap.data.core.sampling import estimate_fps, held_note, hold_gaps


class McapTopic:
    def __init__(self, path: str | Path, topic: str | None = None) -> None:
        self.path = str(path)
        self.note: str | None = None  # set by `read` when frames do not decode (held: which)
        self.held: np.ndarray | None = None
        try:
            self._mf = open_recording(self.path)
        except (OSError, ValueError) as e:
            raise ValueError(f"{self.path}: {e}") from None
        try:
            self.index = self._select(topic)
            self.topic = self.index.info.topic
            self.changes = size_changes(self.index)
            self.end = segments(self.index)[0][1]  # frames up to the first size change
            self.width, self.height = self.index.info.width, self.index.info.height
            if not self.width:  # compressed images and video packets: the size is in the pixels
                errors: dict[int, str] = {}
                first = read_frames(self._mf, self.index, [int(o) for o in self.index.order[:8]],
                                    on_error=lambda o, e: errors.setdefault(int(o), str(e)))
                if not first:
                    o, why = next(iter(errors.items()), (int(self.index.order[0]), "not read"))
                    raise ValueError(f"{self.path}: topic {self.topic}: none of its first frames decodes "
                                     f"(message {o}: {why})")
                self.height, self.width = first[min(first)].shape[:2]
        except Exception:
            self.close()
            raise

    def _select(self, topic: str | None) -> StreamIndex:
        streams, skipped, built = discover(self._mf)
        names = ", ".join(s.topic for s in streams) or "none"
        if topic is None:
            if len(streams) != 1:
                if not streams:
                    why = "; ".join(f"{t}: {r}" for t, r in skipped)
                    raise ValueError(f"{self.path}: no usable camera topic" + (f" ({why})" if why else ""))
                raise ValueError(f"{self.path} has {len(streams)} camera topics: {names}; choose one with --topic")
            chosen = streams[0]
        else:
            hits = [s for s in streams if match_topics(s.topic, [topic])]
            if len(hits) != 1:
                why = dict(skipped).get(topic)
                if why:
                    raise ValueError(f"{self.path}: topic {topic} cannot be tracked: {why}")
                types = _types_of(self._mf, topic)
                if types:
                    raise ValueError(f"{self.path}: topic {topic} holds {types} messages, not images (camera topics: {names})")
                what = "matches several" if hits else "is not one of the"
                raise ValueError(f"{self.path}: --topic {topic} {what} camera topics ({names})")
            chosen = hits[0]
        idx = built.get(chosen.topic) or build_indexes(self._mf, [chosen.topic]).get(chosen.topic)
        if idx is None or len(idx) == 0:
            from bootstap.data.robot.mcap_video import no_keyframe_reason

            why = no_keyframe_reason(idx) or self._mf.damage
            raise ValueError(f"{self.path}: topic {chosen.topic} has no readable frames" + (f" ({why})" if why else ""))
        return idx

    @property
    def frames(self) -> int:
        return self.end

    @property
    def fps(self) -> float | None:
        return estimate_fps(self.index.timestamps)

    @property
    def damage(self) -> str | None:
        return self._mf.damage

    def read(self, max_frames: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(RGB uint8 [T, H, W, 3] in time order, {'log_time_ns', 'publish_time_ns', 'stamp_ns': int64 [T]})."""
        order = self.index.order[: self.end if max_frames is None else min(self.end, max_frames)]
        errors: dict[int, str] = {}
        try:
            got = read_frames(self._mf, self.index, order, on_error=lambda o, e: errors.setdefault(int(o), str(e)))
        except ValueError as e:
            raise ValueError(f"{self.path}: topic {self.topic}: {e}") from None
        changes = self.changes
        sizes = [(t, got[int(o)].shape[:2]) for t, o in enumerate(order) if int(o) in got]
        late = next(((t, hw) for t, hw in sizes if hw != sizes[0][1]), None)
        if late is not None:  # a size seen only in the decoded pixels (video packets)
            (t, (h, w)), (h0, w0) = late, sizes[0][1]
            changes = [{"frame": t, "time_s": float(self.index.timestamps[t]), "from": f"{w0}x{h0}", "to": f"{w}x{h}"}]
            order = order[:t]
        cut = f"{describe_changes(changes)}: tracking frames 0-{len(order) - 1}, before the change" if changes else None
        why = {t: f"message {int(o)}: {errors.get(int(o), 'not read')}" for t, o in enumerate(order) if int(o) not in got}
        if len(why) == len(order):
            raise ValueError(f"{self.path}: topic {self.topic}: no frame decodes ({why[0]})")
        stack, self.held = hold_gaps({t: got[int(o)] for t, o in enumerate(order) if int(o) in got}, len(order))
        notes = [leading_loss(self.index)] + ([held_note(self.held, why)] if why else []) + [cut]  # frame t stays frame t
        if any(notes):
            self.note = f"{self.path}: topic {self.topic}: " + "; ".join(n for n in notes if n)
        frames = list(stack)
        times = {"log_time_ns": self.index.log_ns[order], "publish_time_ns": self.index.publish_ns[order],
                 "stamp_ns": self.index.stamp_ns[order]}
        return np.stack(frames), {k: np.asarray(v, np.int64) for k, v in times.items()}

    def describe(self) -> dict[str, Any]:
        """JSON fields for the outputs: the log, the topic and the clock that orders its frames."""
        return {"log": self.path, "topic": self.topic, "frame_order_clock": self.index.clock}

    def close(self) -> None:
        self._mf.close()

    def __enter__(self) -> "McapTopic":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _types_of(mf: Any, topic: str) -> str | None:
    """The message types of a (non-camera) topic from the file's summary, or None when it has no such topic."""
    s = mf.summary
    if s is None:
        return None
    types = sorted({getattr(s.schemas.get(ch.schema_id), "name", "unknown") for ch in s.channels.values() if ch.topic == topic})
    return ", ".join(types) or None
