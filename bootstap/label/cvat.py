"""CVAT's "CVAT for video 1.1" XML: point tracks out of a label set and into one.

    <annotations><version>1.1</version>
      <meta><task>... <original_size><width>W</width><height>H</height></original_size></task></meta>
      <track id="0" label="point" source="manual">
        <points frame="12" outside="0" occluded="0" keyframe="1" points="30.50,40.00" z_order="0"/> ...

Frames are the input's own frame numbers (a CVAT task made from the same video, or from the MCAP topic's
frames in time order): CVAT frame f is source frame ``start_frame + f * step`` (``<start_frame>``, and
``step=N`` of ``<frame_filter>``), and a clip holds source frames start .. start + T - 1. Coordinates are
pixels of ``<original_size>`` (the input's size when absent), scaled to the label size.

Import follows CVAT's track rules: a shape holds until the next one; between two shapes the position is
interpolated linearly and ``occluded`` is the earlier one's; ``outside="1"`` ends the track until a later
shape; before its first shape a track is absent. Absent and occluded are both TAP-Vid "occluded". A track
becomes one point per clip it is present in (with a visible frame), with the ``keyframe="1"`` shapes as
its keyframes; ``source="auto"`` imports as proposed, anything else as accepted (people labeled it).
A shape with several points ("x1,y1;x2,y2") is one track per point. Importing a file again replaces the
points it made before (matched by track id).

Export writes every point of every clip as one track with a shape per clip frame (as CVAT's own export
does), ``keyframe="1"`` at its keyframes and first frame, ``occluded`` where it is not visible, a closing
``outside="1"`` shape after the clip, ``source="auto"`` for proposed points and "manual" for the rest.
"""

from __future__ import annotations

import datetime
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from bootstap.label.points import from_per_frame
from bootstap.label.session import Session
from model.files import atomic_write

LABEL = "point"


class CvatError(ValueError):
    """A file that is not a readable CVAT for video 1.1 point-track file; one line naming it."""


def _scale(clip_hw: tuple[int, int], size_wh: tuple[int, int]) -> tuple[float, float]:
    """(sx, sy): label pixels per CVAT pixel."""
    h, w = clip_hw
    return w / size_wh[0], h / size_wh[1]


# ----------------------------------------------------------------------------- export
def export_cvat(session: Session, path: Path) -> int:
    """Write every point of the set as CVAT tracks; returns the number of tracks."""
    src = session.provenance
    sw, sh = src["source_size_wh"]
    n_frames = int(src["source_frames"])
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    task = ET.SubElement(ET.SubElement(root, "meta"), "task")
    for tag, value in (("id", "0"), ("name", Path(src["input"]).name), ("size", str(n_frames)),
                       ("mode", "interpolation"), ("overlap", "0"), ("start_frame", "0"),
                       ("stop_frame", str(n_frames - 1)), ("frame_filter", "")):
        ET.SubElement(task, tag).text = value
    label = ET.SubElement(ET.SubElement(task, "labels"), "label")
    ET.SubElement(label, "name").text = LABEL
    ET.SubElement(label, "type").text = "points"
    ET.SubElement(label, "attributes")
    size = ET.SubElement(task, "original_size")
    ET.SubElement(size, "width").text = str(sw)
    ET.SubElement(size, "height").text = str(sh)
    ET.SubElement(task, "source").text = Path(src["input"]).name
    ET.SubElement(root.find("meta"), "dumped").text = datetime.datetime.now().astimezone().isoformat(sep=" ")
    count = 0
    with session.lock:
        for c, clip in enumerate(session.clips):
            sx, sy = _scale(clip.size_hw, (sw, sh))
            for p in session.points[c].values():
                track = ET.SubElement(root, "track", id=str(count), label=LABEL,
                                      source="auto" if p.state == "proposed" else "manual")
                vis = p.visible()
                for t in range(p.frames):
                    x, y = float(p.track[t, 0]) / sx, float(p.track[t, 1]) / sy
                    ET.SubElement(track, "points", frame=str(clip.start + t), outside="0", occluded=str(int(not vis[t])),
                                  keyframe=str(int(t == 0 or t in p.keyframes)), points=f"{x!r},{y!r}", z_order="0")
                end = clip.start + p.frames
                if end < n_frames:
                    x, y = float(p.track[-1, 0]) / sx, float(p.track[-1, 1]) / sy
                    ET.SubElement(track, "points", frame=str(end), outside="1", occluded="0", keyframe="1",
                                  points=f"{x!r},{y!r}", z_order="0")
                count += 1
    ET.indent(root)
    atomic_write(path, b'<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n")
    return count


# ----------------------------------------------------------------------------- import
def _shapes(track: ET.Element, path: Path) -> list[dict[str, Any]]:
    """The track's <points> shapes sorted by frame: frame, outside, occluded, keyframe, xy [K, 2]."""
    out = []
    for s in track.findall("points"):
        try:
            xy = np.array([[float(v) for v in pair.split(",")] for pair in s.get("points", "").split(";")], np.float64)
            if xy.ndim != 2 or xy.shape[1] != 2:
                raise ValueError
            out.append({"frame": int(s.get("frame")), "outside": s.get("outside", "0") == "1",
                        "occluded": s.get("occluded", "0") == "1", "keyframe": s.get("keyframe", "1") == "1",
                        "xy": xy})
        except (TypeError, ValueError):
            raise CvatError(f"{path}: track {track.get('id')}: a <points> shape without frame=\"N\" and "
                            f"points=\"x,y[;x,y...]\" (got frame={s.get('frame')!r} points={s.get('points')!r})") from None
    out.sort(key=lambda d: d["frame"])
    if len({len(d["xy"]) for d in out}) > 1:
        raise CvatError(f"{path}: track {track.get('id')}: the number of points changes between shapes")
    return out


def per_frame(shapes: list[dict[str, Any]], frames: np.ndarray, k: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(xy [F, 2], visible [F]) of point k of a track at the given CVAT frames, by CVAT's track rules."""
    marks = np.array([d["frame"] for d in shapes])
    xy = np.zeros((len(frames), 2))
    vis = np.zeros(len(frames), bool)
    for i, f in enumerate(frames):
        j = int(np.searchsorted(marks, f, side="right")) - 1  # the last shape at or before f
        if j < 0:
            xy[i] = shapes[0]["xy"][k]
            continue
        a = shapes[j]
        xy[i] = a["xy"][k]
        if a["outside"]:
            continue
        vis[i] = not a["occluded"]
        if j + 1 < len(shapes) and not shapes[j + 1]["outside"] and f > a["frame"]:
            b = shapes[j + 1]
            w = (f - a["frame"]) / (b["frame"] - a["frame"])
            xy[i] = (1 - w) * a["xy"][k] + w * b["xy"][k]
    return xy, vis


def _frame_map(meta: ET.Element | None) -> tuple[int, int]:
    """(start_frame, step) of the task: CVAT frame f is source frame start + f * step."""
    start = int((meta.findtext(".//start_frame") if meta is not None else None) or 0)
    step = 1
    filt = (meta.findtext(".//frame_filter") if meta is not None else None) or ""
    for part in filt.split(","):
        if part.strip().startswith("step="):
            step = int(part.split("=", 1)[1])
    return start, step


def import_cvat(session: Session, path: Path) -> dict[str, int]:
    """Add the point tracks of a CVAT for video 1.1 file to the session (saved); returns counts."""
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise CvatError(f"{path}: not readable XML ({e})") from None
    version = (root.findtext("version") or "").strip()
    if root.tag != "annotations" or version != "1.1":
        raise CvatError(f"{path}: not a CVAT 1.1 file (root <{root.tag}>, version {version or 'none'})")
    tracks = root.findall("track")
    if not tracks and root.findall("image"):
        raise CvatError(f"{path}: a 'CVAT for images 1.1' file (per-image shapes); export the task as "
                        "'CVAT for video 1.1' (tracks)")
    meta = root.find("meta")
    try:
        start, step = _frame_map(meta)
        ow, oh = meta.findtext(".//original_size/width") if meta is not None else None, \
            meta.findtext(".//original_size/height") if meta is not None else None
        size_wh = (int(ow), int(oh)) if ow and oh else tuple(session.provenance["source_size_wh"])
    except ValueError as e:
        raise CvatError(f"{path}: bad <meta> ({e})") from None
    counts = {"tracks": 0, "points": 0, "skipped": 0, "other_shapes": 0}
    with session.lock:
        for tr in tracks:
            shapes = _shapes(tr, path)
            if not shapes:
                counts["other_shapes"] += 1  # a box, polygon, ... track
                continue
            counts["tracks"] += 1
            for k in range(len(shapes[0]["xy"])):
                counts["points"] += _import_point(session, shapes, k, tr, start, step, size_wh, counts)
        session.save()
    return counts


def _import_point(session: Session, shapes: list[dict[str, Any]], k: int, tr: ET.Element, start: int, step: int,
                  size_wh: tuple[int, int], counts: dict[str, int]) -> int:
    """Point k of a track into every clip where it is visible; returns how many points it made."""
    made = 0
    for c, clip in enumerate(session.clips):
        t_len = len(clip.frames)
        src = clip.start + np.arange(t_len)  # source frames of the clip -> CVAT frames where the task has them
        on = (src - start) % step == 0
        cv_frames = (src - start) // step
        xy, vis = per_frame(shapes, cv_frames, k)
        vis &= on & (cv_frames >= 0)
        if not vis.any():
            continue
        sx, sy = _scale(clip.size_hw, size_wh)
        track = (xy * np.array([sx, sy])).astype(np.float32)
        keys = [t for t in range(t_len) if on[t] and any(d["keyframe"] and d["frame"] == cv_frames[t] for d in shapes)]
        origin = f"cvat:{tr.get('id')}" + (f".{k}" if len(shapes[0]["xy"]) > 1 else "")
        old = [p.id for p in session.points[c].values() if p.origin == origin]
        pid = old[0] if old else session.next_id
        accepted = tr.get("source", "manual") != "auto"
        session.put(c, from_per_frame(pid, track, vis, keys or [int(np.argmax(vis))], origin, accepted))
        made += 1
    if not made:
        counts["skipped"] += 1
    return made
