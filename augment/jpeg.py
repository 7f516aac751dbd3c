"""JPEG re-encoding corruption, frame by frame, with seeded qualities.

`jpeg` is the numpy/cv2 version for data-loader workers (RGB uint8 in, RGB uint8 out);
`jpeg_torch` goes through torchvision.io (nvjpeg when the frames are on a CUDA device).
"""

from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np

QualitySpec = int | tuple[int, int] | Sequence[int] | np.ndarray


def sample_quality(
    rng: np.random.Generator | None,
    quality: QualitySpec,
    num_frames: int,
    per_frame: bool = False,
) -> np.ndarray:
    """Per-frame JPEG qualities, int [T].

    quality: an int (every frame); a (lo, hi) tuple or list, integers uniform in [lo, hi]
    inclusive, one draw per clip, or one per frame when per_frame; or an explicit np.ndarray
    of T values.
    rng None draws from fresh OS entropy (not reproducible).
    """
    if np.ndim(quality) == 0:
        q = np.full(num_frames, int(quality))
    elif not isinstance(quality, np.ndarray) and len(quality) == 2:
        lo, hi = int(quality[0]), int(quality[1])
        if lo > hi:
            raise ValueError(f"jpeg quality range must have lo <= hi, got {quality}")
        rng = np.random.default_rng() if rng is None else rng
        q = rng.integers(lo, hi, endpoint=True, size=num_frames if per_frame else 1)
        q = np.broadcast_to(q, (num_frames,)).copy()
    else:
        q = np.asarray(quality, dtype=np.int64).reshape(-1)
        if len(q) != num_frames:
            raise ValueError(f"expected {num_frames} per-frame qualities, got {len(q)}")
    if q.min(initial=1) < 1 or q.max(initial=100) > 100:
        raise ValueError(f"jpeg qualities must lie in [1, 100], got {q.min()}..{q.max()}")
    return q.astype(np.int64)


def jpeg_frame(frame: np.ndarray, quality: int) -> np.ndarray:
    """Encode and decode one RGB uint8 image [H, W, 3] at this quality (libjpeg, 4:2:0)."""
    bgr = np.ascontiguousarray(frame[..., ::-1])
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2.imencode failed")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]


def jpeg(
    video: np.ndarray,
    quality: QualitySpec = (15, 95),
    rng: np.random.Generator | None = None,
    per_frame: bool = False,
) -> np.ndarray:
    """JPEG-encode/decode each frame of an RGB uint8 video [T, H, W, 3].

    Qualities follow `sample_quality` (a range draws from `rng`, so the output is fixed by the
    generator's state). Use sample_quality + an explicit sequence to know the values used.
    """
    video = np.asarray(video)
    if video.dtype != np.uint8 or video.ndim != 4 or video.shape[-1] != 3:
        raise ValueError(f"video must be uint8 [T, H, W, 3], got {video.dtype} {video.shape}")
    q = sample_quality(rng, quality, len(video), per_frame)
    out = np.empty_like(video)
    for t in range(len(video)):
        out[t] = jpeg_frame(video[t], q[t])
    return out


def jpeg_torch(frames: Any, qualities: Sequence[int]) -> Any:
    """JPEG round trip of uint8 tensors [N, H, W, 3] through torchvision.io, on their device.

    One quality per frame; frames sharing a quality are encoded in one batched call.
    """
    import warnings

    import torch

    with warnings.catch_warnings():  # torchvision >= 0.29 flags its image codecs as deprecated
        warnings.simplefilter("ignore", DeprecationWarning)
        from torchvision.io import decode_jpeg, encode_jpeg

    chw = frames.permute(0, 3, 1, 2).contiguous()
    out = torch.empty_like(chw)
    q = [int(v) for v in qualities]
    if len(q) != len(chw):
        raise ValueError(f"expected {len(chw)} qualities, got {len(q)}")
    for qv in sorted(set(q)):
        idx = [i for i in range(len(q)) if q[i] == qv]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            data = encode_jpeg([chw[i] for i in idx], quality=qv)
            dec = decode_jpeg([d.cpu() for d in data], device=chw.device)
        for i, img in zip(idx, dec):
            out[i] = img
    return out.permute(0, 2, 3, 1)
