"""Camera message payloads -> RGB uint8 [H, W, 3] (raw pixel buffers and JPEG/PNG files).

Raw buffers follow the ROS `sensor_msgs/Image` conventions (also used by `foxglove.RawImage`):
rows are `step` bytes apart (padding after `width * bytes_per_pixel` is dropped), and
multi-byte encodings honour `is_bigendian`. Depth encodings raise `DepthImage` and encodings
that are not camera pictures raise `UnsupportedImage`; both are ValueErrors whose message is the
reason a reader logs when it skips the stream. JPEG/PNG/WebP headers are checked against a size cap
(`check_size`) before any pixel is decoded. See docs/mcap.md §2.1 for the Bayer code map.
"""

from __future__ import annotations

import io

import cv2
import numpy as np


class UnsupportedImage(ValueError):
    """The payload is not a picture this project can turn into RGB."""


class DepthImage(UnsupportedImage):
    """The payload is a depth map, not a colour/grey camera picture."""


class ImageTooLarge(UnsupportedImage):
    """The header claims more pixels than `MAX_IMAGE_PIXELS` / `MAX_IMAGE_SIDE` (checked before decoding)."""


# A header is checked against these before any pixel is decoded: a damaged or hostile file that claims
# 60000x60000 would otherwise be a 10 GB allocation (or an OpenCV assertion, above its own 2^30-pixel cap).
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 1 << 26  # 67 Mpx, 8192 x 8192

DEPTH_ENCODINGS = {"16uc1", "32fc1", "16sc1", "32sc1", "64fc1"}

# ROS bayer name -> OpenCV code. OpenCV's legacy names are shifted by one pixel (cv_bridge map).
_BAYER = {
    "bayer_rggb": cv2.COLOR_BayerBG2RGB,
    "bayer_bggr": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg": cv2.COLOR_BayerGB2RGB,
}

# encoding -> (channels, bytes per channel)
_LAYOUT = {
    "rgb8": (3, 1), "bgr8": (3, 1), "8uc3": (3, 1),
    "rgba8": (4, 1), "bgra8": (4, 1), "8uc4": (4, 1),
    "mono8": (1, 1), "8uc1": (1, 1),
    "mono16": (1, 2),
    "rgb16": (3, 2), "bgr16": (3, 2), "rgba16": (4, 2), "bgra16": (4, 2),
    "uyvy": (2, 1), "yuv422": (2, 1), "yuyv": (2, 1), "yuv422_yuy2": (2, 1),
}
for _name in _BAYER:
    _LAYOUT[_name + "8"] = (1, 1)
    _LAYOUT[_name + "16"] = (1, 2)


def is_depth_encoding(encoding: str) -> bool:
    return encoding.strip().lower() in DEPTH_ENCODINGS


def _to8(a: np.ndarray) -> np.ndarray:
    """uint16 -> uint8 by round(v * 255 / 65535), the cv_bridge scaling."""
    return ((a.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)


def _gray3(g: np.ndarray) -> np.ndarray:
    return np.repeat(g[:, :, None], 3, axis=2)


def decode_raw(width: int, height: int, encoding: str, step: int, data: bytes, is_bigendian: bool = False) -> np.ndarray:
    """Decode one raw pixel buffer to RGB uint8 [height, width, 3]."""
    enc = encoding.strip().lower()
    if enc in DEPTH_ENCODINGS:
        raise DepthImage(f"depth encoding {encoding!r}")
    if enc == "nv21":
        buf = np.frombuffer(data, np.uint8)
        need = width * height * 3 // 2
        if buf.size < need:
            raise UnsupportedImage(f"nv21 buffer of {buf.size} bytes for {width}x{height}")
        return cv2.cvtColor(buf[:need].reshape(height * 3 // 2, width), cv2.COLOR_YUV2RGB_NV21)
    if enc not in _LAYOUT:
        raise UnsupportedImage(f"unsupported image encoding {encoding!r}")
    if width <= 0 or height <= 0:
        raise UnsupportedImage(f"empty image {width}x{height}")
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise ImageTooLarge(f"raw image of {width}x{height} px, over the cap of {MAX_IMAGE_SIDE} px a side")
    ch, bpc = _LAYOUT[enc]
    row = width * ch * bpc
    step = step or row
    if step < row:
        raise UnsupportedImage(f"step {step} < width*bytes_per_pixel {row} ({encoding})")
    buf = np.frombuffer(data, np.uint8)
    if buf.size < step * (height - 1) + row:
        raise UnsupportedImage(f"{buf.size} bytes for {height} rows of step {step} ({encoding})")
    if buf.size < step * height:  # last row without its padding
        buf = np.concatenate([buf, np.zeros(step * height - buf.size, np.uint8)])
    rows = buf[: step * height].reshape(height, step)[:, :row]
    if bpc == 2:
        dt = np.dtype(">u2" if is_bigendian else "<u2")
        px = np.ascontiguousarray(rows).view(dt).astype(np.uint16).reshape(height, width, ch)
    else:
        px = rows.reshape(height, width, ch)

    if enc.startswith("bayer_"):
        mosaic = np.ascontiguousarray(px[:, :, 0])
        rgb = cv2.cvtColor(mosaic, _BAYER[enc[:10]])
        return _to8(rgb) if bpc == 2 else rgb
    if enc in ("uyvy", "yuv422"):
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_YUV2RGB_UYVY)
    if enc in ("yuyv", "yuv422_yuy2"):
        return cv2.cvtColor(np.ascontiguousarray(px), cv2.COLOR_YUV2RGB_YUY2)
    if bpc == 2:
        px = _to8(px)
    if ch == 1:
        return _gray3(px[:, :, 0])
    if enc.startswith("bgr") or enc in ("8uc3", "8uc4"):
        px = px[:, :, 2::-1]
    return np.ascontiguousarray(px[:, :, :3])


def sniff_format(data: bytes) -> str | None:
    """'jpeg' / 'png' / 'webp' from the magic bytes, else None."""
    head = bytes(data[:12])
    if head[:2] == b"\xff\xd8":
        return "jpeg"
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return "png"
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) that a JPEG/PNG/WebP header claims, parsed without decoding any pixel (PIL reads
    the header lazily; its plugin classes skip PIL's own size warning); None when the header is unreadable."""
    from PIL import JpegImagePlugin, PngImagePlugin, WebPImagePlugin

    plugin = {"jpeg": JpegImagePlugin.JpegImageFile, "png": PngImagePlugin.PngImageFile,
              "webp": WebPImagePlugin.WebPImageFile}.get(sniff_format(data) or "")
    if plugin is None:
        return None
    try:
        with plugin(io.BytesIO(bytes(data))) as im:
            return int(im.size[0]), int(im.size[1])
    except Exception:  # a garbled header: the decoder below says what it makes of it
        return None


def check_size(data: bytes) -> None:
    """Raise `ImageTooLarge` when the header claims more than the caps allow."""
    size = header_size(data)
    if size is None:
        return
    w, h = size
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise ImageTooLarge(f"{sniff_format(data)} header claims {w}x{h} px, over the cap of "
                            f"{MAX_IMAGE_SIDE} px a side and {MAX_IMAGE_PIXELS} px in all; not decoded")


def decode_compressed(data: bytes, fmt: str = "") -> np.ndarray:
    """Decode a JPEG/PNG (or WebP) file payload to RGB uint8; the `fmt` string only flags depth.

    The pixels are BGR/grey whatever `fmt` claims (docs/mcap.md §2.2), so the magic bytes decide.
    16-bit PNGs are scaled to 8 bits.
    """
    f = (fmt or "").lower()
    if "compresseddepth" in f:
        raise DepthImage(f"compressedDepth payload ({fmt!r})")
    if any(d in f.replace(" ", "").split(";")[0] for d in DEPTH_ENCODINGS):
        raise DepthImage(f"compressed depth encoding ({fmt!r})")
    if sniff_format(data) is None:
        raise UnsupportedImage(f"not a JPEG/PNG/WebP payload (format {fmt!r})")
    check_size(data)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:  # OpenCV's own checks (size, corrupt streams) raise instead of returning None
        raise UnsupportedImage(f"undecodable {sniff_format(data)} payload ({str(e).strip().splitlines()[-1][:120]})") from None
    if img is None:
        raise UnsupportedImage(f"undecodable {sniff_format(data)} payload")
    if img.dtype == np.uint16:
        img = _to8(img)
    elif img.dtype != np.uint8:
        raise UnsupportedImage(f"compressed image of dtype {img.dtype}")
    if img.ndim == 2:
        return _gray3(img)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
