"""A robot recording, MCAP or ROS bag, opened behind one interface.

    with open_recording("run1.bag") as rec:          # McapFile or BagFile, chosen by `inputs.sniff`
        streams, skipped, built = mcap_reader.discover(rec, ["/camera/*"])

Both backends give the same things to `mcap_reader` (discover, build_indexes, read_frames), so
the clip source, `bootstap ingest`, `bootstap inspect` and `bootstap track --topic` read bags and
MCAP files with the same code: `mcap_reader.McapFile` for ``.mcap`` files, `bag_reader.BagFile`
for ROS 1 ``.bag`` files, ROS 2 ``.db3`` files and ROS 2 bag folders (metadata.yaml + storage).
"""

from __future__ import annotations

import os
from typing import Any

from bootstap.data.core.inputs import sniff

RECORDING_KINDS = ("mcap", "bag")


def recording_kind(path: str | os.PathLike) -> str:
    """'bag' for ROS bags (files and ROS 2 bag folders), else 'mcap'."""
    return "bag" if sniff(os.fspath(path)) == "bag" else "mcap"


def open_recording(path: str | os.PathLike, kind: str | None = None) -> Any:
    """An open `McapFile` or `BagFile`; a file neither can read raises ValueError (OSError when missing)."""
    kind = kind or recording_kind(path)
    if kind == "bag":
        from bootstap.data.robot.bag_reader import BagFile

        return BagFile(os.fspath(path))
    from bootstap.data.robot.mcap_reader import McapFile

    return McapFile(os.fspath(path))


def header_of(rec: Any) -> dict[str, Any]:
    """The container facts `inspect` prints: MCAP profile and library, or the bag format and storage."""
    from bootstap.data.robot.bag_reader import BagFile

    if isinstance(rec, BagFile):
        return rec.header
    try:
        h = rec._reader.get_header()
        return {"profile": h.profile, "library": h.library}
    except Exception as e:  # a damaged header does not stop the topic listing; it is reported
        return {"error": f"header unreadable: {type(e).__name__}: {e}"}


__all__ = ["RECORDING_KINDS", "recording_kind", "open_recording", "header_of"]
