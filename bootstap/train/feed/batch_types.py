"""What one training step consumes: the real (pseudo-labelled) and synthetic (supervised) streams.

Shared by the data side (`bootstap.train.feed.batches` builds them) and the algorithm
(`bootstap.train.step` consumes them), so neither imports the other.
"""

from __future__ import annotations

import dataclasses

import torch


@dataclasses.dataclass
class StudentSource:
    """What the device renders the student views from (augment.device != cpu)."""

    crops: list  # per clip: uint8 [T, h_i, w_i, 3], the part of the source clip the view reads
    matrices: torch.Tensor  # float64 [B, T, 3, 3]: crop raster (x, y) -> student raster (x, y)
    quality: torch.Tensor  # int64 [B, T]: JPEG quality per frame, -1 = no JPEG
    out_size: tuple  # (h, w) of the view
    antialias: bool = True

    def to(self, device: torch.device, non_blocking: bool = False) -> "StudentSource":
        return dataclasses.replace(self, crops=[c.to(device, non_blocking=non_blocking) for c in self.crops])


@dataclasses.dataclass
class RealBatch:
    teacher_video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1] (uint8 from data workers): clean full frame, model size
    student_video: torch.Tensor | None  # [B, T, h, w, 3] in [-1, 1]: warped + corrupted view (None until rendered)
    matrices: torch.Tensor  # [B, T, 3, 3]: teacher raster (x, y) -> student raster (x, y)
    weight: torch.Tensor  # [B]: 0 for a bad clip (kept in the batch so ranks stay in step)
    frame_valid: torch.Tensor  # bool [B, T]: False on padded frames (data.pad_short), never supervised
    student_source: StudentSource | None = None  # set instead of student_video when the device renders it
    # the clean frames at pseudo_label.refine.size (model.refine.refine_view), zero-padded to the batch's largest
    refine_frames: torch.Tensor | None = None  # uint8 [B, T, H, W] gray
    refine_hw: torch.Tensor | None = None  # int64 [B, 2]: each clip's (h, w) within refine_frames


@dataclasses.dataclass
class SynBatch:
    video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]
    query_points: torch.Tensor  # [B, Q, 3] (t, y, x) model pixels
    tracks_yx: torch.Tensor  # [B, T, Q, 2] (y, x) model pixels
    visible: torch.Tensor  # [B, T, Q] bool
    weight: torch.Tensor  # [B, Q]


@dataclasses.dataclass
class Batch:
    real: RealBatch | None = None
    syn: SynBatch | None = None

    def to(self, device: torch.device) -> "Batch":
        """On `device`; uint8 videos (as data workers send them: a quarter of the bytes to copy) are scaled to
        [-1, 1] there, after the copy, exactly as `model.frames.to_model_range` scales them."""
        def move(k, v):
            if v is None:
                return None
            v = v.to(device, non_blocking=True)
            return v.float().div_(127.5).sub_(1.0) if k in VIDEO_FIELDS and v.dtype == torch.uint8 else v

        def each(x):
            if x is None:
                return None
            # shallow (dataclasses.asdict would deep-copy every tensor first)
            return type(x)(**{f.name: move(f.name, getattr(x, f.name)) for f in dataclasses.fields(x)})

        return Batch(each(self.real), each(self.syn))


VIDEO_FIELDS = ("teacher_video", "student_video", "video")  # uint8 or [-1, 1] float until `Batch.to`
