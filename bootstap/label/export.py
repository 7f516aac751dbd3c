"""The labeled set: a TAP-Vid pickle of the accepted points and a JSON of their keyframes and provenance.

``SET.pkl`` is the DAVIS layout `bootstap eval data.path=SET.pkl` reads (`tapvid.write_tapvid_pickle`): a
dict clip name -> {'video': uint8 [T, H, W, 3] at the label size, 'points': float32 [N, T, 2] (x, y) / (W, H),
'occluded': bool [N, T]}. Only accepted points are written, and only clips that have one; a point
is occluded where it was set so or where its position is outside the frame (TAP-Vid's rule).
``SET.json``: the input, topic, per-clip source frames and time range, the tool version, the checkpoints
that proposed tracks, and per point its state, keyframes and visibility events.
"""

from __future__ import annotations

import datetime
from pathlib import Path
from typing import Any

import numpy as np

from augment.affine import inside_view
from bootstap.label.session import Session
from model.files import atomic_write_json

COORDINATES = ("points: (x, y) pixels of the frames in the pickle, raster convention (pixel i spans [i, i+1)); "
               "the pickle stores them divided by (W, H)")


def json_path(out: Path) -> Path:
    return out.with_suffix(".json")


def tool_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"bootstap {version('bootstap')}"
    except PackageNotFoundError:
        return "bootstap (not installed)"


def labeled_videos(session: Session) -> dict[str, dict[str, np.ndarray]]:
    """Clip name -> TAP-Vid video dict of the accepted points (clips without one left out)."""
    out = {}
    for c, clip in enumerate(session.clips):
        pts = [p for p in session.points[c].values() if p.accepted]
        if not pts:
            continue
        h, w = clip.size_hw
        tracks = np.stack([p.track for p in pts]).astype(np.float32)
        occluded = np.stack([~p.visible() for p in pts]) | ~inside_view(tracks, (h, w))
        out[clip.name] = {"video": clip.frames, "points": tracks / np.array([w, h], np.float32), "occluded": occluded}
    return out


def describe(session: Session) -> dict[str, Any]:
    clips = []
    for c, clip in enumerate(session.clips):
        pts = [{"id": p.id, "state": p.state, "origin": p.origin,
                "keyframes": [[t, *p.keyframes[t]] for t in sorted(p.keyframes)],
                "visibility_events": [[t, p.events[t]] for t in sorted(p.events)]}
               for p in session.points[c].values()]
        clips.append({**clip.describe(), "size_hw": list(clip.size_hw), "points": pts})
    return {"tool": tool_version(), "written": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            **session.provenance, "settings": session.settings, "coordinates": COORDINATES, "clips": clips}


def write_set(session: Session, out: Path) -> dict[str, int]:
    """Write SET.pkl and SET.json; returns the counts ({'videos', 'points'}). No accepted point: nothing is written."""
    from bootstap.data.labeled.tapvid import write_tapvid_pickle

    with session.lock:
        videos = labeled_videos(session)
        meta = describe(session)
    n = sum(len(v["points"]) for v in videos.values())
    if videos:
        write_tapvid_pickle(out, videos, layout="davis")
        atomic_write_json(json_path(out), meta, indent=1)
    return {"videos": len(videos), "points": n}
