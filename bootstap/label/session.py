"""The labels of one `bootstap label` set: clips, points, per-clip undo, and the sidecar JSON they live in.

Every edit is written to the sidecar (``SET.label.json`` beside ``--out SET.pkl``) before it is
answered, atomically (temp file + rename), so killing the server loses at most the edit in flight, and
running the same command again resumes. The sidecar records the settings that decide the clips (input,
topic, clip length, count, size) and each clip's source frames; a sidecar made with other settings, or
from an input that now gives other clips, is refused (a `SessionError` saying which).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any, Sequence

from bootstap.label.clips import LabelClip
from bootstap.label.points import Point
from bootstap.label.propose import Proposer
from model.files import atomic_write_json

FORMAT = "bootstap-label"
VERSION = 1
UNDO_DEPTH = 100  # edits kept per clip


class SessionError(ValueError):
    """A sidecar that cannot be resumed with this command; one line."""


class Missing(LookupError):
    """A clip, frame or point that does not exist; one line, a 404 answer."""


class EditError(ValueError):
    """An edit that cannot be made (no such point, a frame outside the clip, ...); one line, a 4xx answer."""


def sidecar_path(out: Path) -> Path:
    return out.with_name(out.stem + ".label.json")


class Session:
    def __init__(self, clips: Sequence[LabelClip], settings: dict[str, Any], path: Path, proposer: Proposer | None,
                 provenance: dict[str, Any]) -> None:
        self.clips = list(clips)
        self.settings = settings
        self.path = path
        self.proposer = proposer
        self.provenance = provenance  # input description, checkpoints and refine used, tool version
        self.points: list[dict[int, Point]] = [{} for _ in self.clips]
        self.undo_stack: list[list[dict[str, Any]]] = [[] for _ in self.clips]
        self.next_id = 0
        self.lock = threading.RLock()

    # ------------------------------------------------------------------ sidecar
    @classmethod
    def open(cls, clips: Sequence[LabelClip], settings: dict[str, Any], path: Path, proposer: Proposer | None,
             provenance: dict[str, Any]) -> "Session":
        """The session ``path`` holds (checked against these settings and clips), else a new one, saved there."""
        s = cls(clips, settings, path, proposer, provenance)
        if path.exists():
            s._load(path)
        else:
            s.save()  # the settings and clips are on record from the start
        return s

    def _load(self, path: Path) -> None:
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise SessionError(f"{path}: unreadable sidecar ({e}); move it away to start afresh") from None
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise SessionError(f"{path}: not a bootstap label sidecar")
        old = d.get("settings", {})
        diff = [f"{k} {json.dumps(old.get(k))} there, {json.dumps(v)} now" for k, v in self.settings.items()
                if old.get(k) != v]
        if diff:
            raise SessionError(f"{path} was made with other settings ({'; '.join(diff)}); use another --out, "
                               "or the same settings")
        theirs = [(c["name"], c["start"], c["frames"], list(c["size_hw"])) for c in d["clips"]]
        mine = [(c.name, c.start, len(c.frames), list(c.size_hw)) for c in self.clips]
        if theirs != mine:
            raise SessionError(f"{path}: the input now gives other clips than when it was labeled "
                               f"({len(theirs)} there, {len(mine)} now, first {theirs[:1]} vs {mine[:1]}); "
                               "use another --out")
        for c, clip in enumerate(self.clips):
            for p in d["points"][c]:
                try:
                    point = Point.from_json(p, len(clip.frames))
                except (ValueError, KeyError, TypeError) as e:
                    raise SessionError(f"{path}: clip {clip.name}: {e}") from None
                self.points[c][point.id] = point
            self.undo_stack[c] = list(d.get("undo", [[]] * len(self.clips))[c])
        self.next_id = max([int(d.get("next_id", 0))] + [pid + 1 for pts in self.points for pid in pts])
        prev = d.get("provenance", {})
        for key in ("checkpoints", "refine"):  # every model that proposed tracks in this set, in order
            seen = list(prev.get(key, []))
            self.provenance[key] = seen + [v for v in self.provenance.get(key, []) if v not in seen]

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "version": VERSION, "settings": self.settings, "provenance": self.provenance,
                "clips": [{"name": c.name, "start": c.start, "frames": len(c.frames), "size_hw": list(c.size_hw)}
                          for c in self.clips],
                "next_id": self.next_id,
                "points": [[p.to_json() for p in pts.values()] for pts in self.points],
                "undo": self.undo_stack}

    def save(self) -> None:
        atomic_write_json(self.path, self.to_json())

    # ------------------------------------------------------------------ edits
    def clip(self, c: int) -> LabelClip:
        if not 0 <= c < len(self.clips):
            raise Missing(f"no clip {c} (clips 0-{len(self.clips) - 1})")
        return self.clips[c]

    def point(self, c: int, pid: int) -> Point:
        self.clip(c)
        if pid not in self.points[c]:
            raise Missing(f"no point {pid} in clip {c}")
        return self.points[c][pid]

    def _check(self, c: int, t: int, x: float | None = None, y: float | None = None) -> None:
        clip = self.clip(c)
        n, (h, w) = len(clip.frames), clip.size_hw
        if not 0 <= t < n:
            raise Missing(f"no frame {t} in clip {c} (frames 0-{n - 1})")
        if x is not None and not (0 <= x < w and 0 <= y < h):
            raise EditError(f"({x}, {y}) is outside the {w}x{h} frame")

    def _record(self, c: int, pid: int, before: Point | None) -> None:
        self.undo_stack[c].append({"id": pid, "before": None if before is None else before.to_json()})
        del self.undo_stack[c][:-UNDO_DEPTH]

    def _propose(self, c: int, p: Point, lo: int = 0, hi: int | None = None) -> None:
        if self.proposer is not None:
            self.proposer.fill(c, p, lo, hi)

    def add(self, c: int, t: int, x: float, y: float) -> Point:
        """A click: a new point with a keyframe at (t, x, y), tracked through the clip."""
        with self.lock:
            self._check(c, t, x, y)
            p = Point.new(self.next_id, len(self.clips[c].frames), t, x, y)
            self._propose(c, p)
            self.next_id += 1  # saved with the point: a resumed session never hands its id out again
            try:
                self._apply(c, p.id, p)
            except BaseException:
                self.next_id -= 1
                raise
            return p

    def correct(self, c: int, pid: int, t: int, x: float, y: float) -> Point:
        """A drag: keyframe (t, x, y), the track between its neighbouring keyframes re-tracked."""
        with self.lock:
            self._check(c, t, x, y)
            old = self.point(c, pid)
            p = old.copy()
            p.keyframes[t] = (float(x), float(y))
            p.accepted, p.edited = False, True
            self._propose(c, p, *p.segment(t))
            return self._apply(c, pid, p)

    def set_visible(self, c: int, pid: int, t: int, visible: bool) -> Point:
        """'occluded from here' (False) or 'visible again' (True) at frame t."""
        with self.lock:
            self._check(c, t)
            old = self.point(c, pid)
            p = old.copy()
            p.events[t] = bool(visible)
            p.accepted, p.edited = False, True
            return self._apply(c, pid, p)

    def accept(self, c: int, pid: int, accepted: bool = True) -> Point:
        with self.lock:
            old = self.point(c, pid)
            p = old.copy()
            p.accepted = bool(accepted)
            return self._apply(c, pid, p)

    def delete(self, c: int, pid: int) -> None:
        with self.lock:
            self.point(c, pid)
            self._apply(c, pid, None)

    def undo(self, c: int) -> int | None:
        """Undo the last edit of clip c; the id of the point it touched (None: nothing to undo)."""
        with self.lock:
            self.clip(c)
            if not self.undo_stack[c]:
                return None
            entry = self.undo_stack[c].pop()
            pid = int(entry["id"])
            if entry["before"] is None:
                self.points[c].pop(pid, None)
            else:
                self.points[c][pid] = Point.from_json(entry["before"], len(self.clips[c].frames))
            self.save()
            return pid

    def put(self, c: int, p: Point) -> None:
        """Add or replace a whole point (an import), undoable like an edit; saved by the caller (`save`)."""
        with self.lock:
            self._record(c, p.id, self.points[c].get(p.id))
            self.points[c][p.id] = p
            self.next_id = max(self.next_id, p.id + 1)

    def _apply(self, c: int, pid: int, new: Point | None) -> Point | None:
        """Put ``new`` (None: remove) in place of point pid, undoably, and save; a failed save undoes it."""
        old = self.points[c].get(pid)
        if new is None:
            self.points[c].pop(pid, None)
        else:
            self.points[c][pid] = new
        self._record(c, pid, old)
        try:
            self.save()
        except BaseException:
            self.undo_stack[c].pop()
            if old is None:
                self.points[c].pop(pid, None)
            else:
                self.points[c][pid] = old
            raise
        return new

    # ------------------------------------------------------------------ views
    def counts(self) -> dict[str, int]:
        out = {"proposed": 0, "corrected": 0, "accepted": 0}
        for pts in self.points:
            for p in pts.values():
                out[p.state] += 1
        return out
