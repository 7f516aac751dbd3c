"""Image size changes inside one camera topic (a camera reconfigured mid-log): found, said once, cut there.

The size of every message is known at indexing time without decoding pixels: a raw image carries its
width and height, a JPEG/PNG/WebP payload claims its size in its header (`image_decode.header_size`).
Video packets (H.264/H.265) have no such field here: their size is seen only when frames are decoded, and
a clip holding both sizes is then left out with its reason (`sampling.cut_clip`). A header that cannot be
read, or that claims more than the decoder's caps (a garbled frame, which costs that frame alone), is
*unknown* and never counts as a change.

**Choice: cut, not resize.** A topic whose size changes is split at every change into *segments* of one
size; clips are cut from each segment on its own, so no clip spans a change and no frame is scaled
(a resized frame would move every track of the clip, and the two sizes may not even share an aspect
ratio or field of view). The frames at the end of a segment that do not fill a clip are lost, as at the
end of a stream. Each change is said once per topic with its frame index (in the topic's frame order) and
its time: by `ingest` (a manifest entry, and ``size_changes`` in the topic's record), by training (one
warning per stream), by `track` (which tracks the first segment) and by `inspect`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bootstap.data.media.image_decode import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, header_size

UNKNOWN = (0, 0)


def message_size(cm: Any) -> tuple[int, int]:
    """(width, height) of one `CameraMessage` without decoding pixels; (0, 0) when not known so."""
    if cm.kind == "raw":
        w, h = int(cm.width), int(cm.height)
    elif cm.kind == "compressed":
        w, h = header_size(cm.data) or UNKNOWN
    else:
        return UNKNOWN
    if w <= 0 or h <= 0 or w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        return UNKNOWN
    return w, h


def _sizes_in_order(index: Any) -> np.ndarray:
    """int [len(index), 2]: (width, height) of each frame in frame order, unknown ones filled from the last known."""
    sizes = getattr(index, "sizes", None)
    if sizes is None or len(sizes) == 0:
        return np.zeros((len(index), 2), np.int64)
    out = np.asarray(sizes, np.int64)[index.order].copy()
    last = None
    for t in range(len(out)):
        if out[t].any():
            last = out[t].copy()
        elif last is not None:
            out[t] = last
    known = np.flatnonzero(out.any(axis=1))
    if len(known):
        out[: known[0]] = out[known[0]]  # unknown frames before the first known size take it
    return out


def size_changes(index: Any) -> list[dict[str, Any]]:
    """Every change of frame size in a `StreamIndex`, as {'frame', 'time_s', 'from', 'to'} (sizes 'WxH')."""
    if index is None or len(index) < 2:
        return []
    s = _sizes_in_order(index)
    out = []
    for t in np.flatnonzero(np.any(s[1:] != s[:-1], axis=1) & s[:-1].any(axis=1)) + 1:
        out.append({"frame": int(t), "time_s": float(index.timestamps[t]),
                    "from": f"{s[t - 1][0]}x{s[t - 1][1]}", "to": f"{s[t][0]}x{s[t][1]}"})
    return out


def segments(index: Any) -> list[tuple[int, int]]:
    """[lo, hi) frame ranges of one size each, in frame order (one range for a topic of one size)."""
    n = len(index) if index is not None else 0
    cuts = [c["frame"] for c in size_changes(index)]
    edges = [0, *cuts, n]
    return [(lo, hi) for lo, hi in zip(edges[:-1], edges[1:]) if hi > lo]


def describe(changes: list[dict[str, Any]]) -> str:
    """One line for every change of a topic: 'frame size changes at frame 10 (t=... s) from 48x32 to 32x24'."""
    parts = [f"at frame {c['frame']} (t={c['time_s']:.3f} s) from {c['from']} to {c['to']}" for c in changes]
    return "frame size changes " + "; ".join(parts)


__all__ = ["describe", "message_size", "segments", "size_changes"]
