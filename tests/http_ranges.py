"""Test HTTP servers: answer a GET with the body or the byte range it asks for (what fsspec's reads need)."""

from __future__ import annotations


def send_ranged(handler, data: bytes) -> tuple[bytes, tuple[int, int] | None]:
    """Send the status line and headers for `data` (206 and Content-Range for a `Range: bytes=lo-hi` request,
    else 200); return (the body to write, the (lo, hi) range served or None)."""
    rng = handler.headers.get("Range")
    span = None
    if rng:
        lo, hi = rng.removeprefix("bytes=").split("-")
        lo, hi = int(lo), min(int(hi) if hi else len(data) - 1, len(data) - 1)
        span = (lo, hi)
        handler.send_response(206)
        handler.send_header("Content-Range", f"bytes {lo}-{hi}/{len(data)}")
        data = data[lo:hi + 1]
    else:
        handler.send_response(200)
    handler.send_header("Content-Length", str(len(data)))
    handler.send_header("Accept-Ranges", "bytes")
    handler.end_headers()
    return data, span
