"""What one training step consumes: the real (pseudo-labelled) and synthetic (supervised) streams.

Shared by the data side (`bootstap.train.batches` builds them) and the algorithm
(`bootstap.train.step` consumes them), so neither imports the other.
"""

from __future__ import annotations

import dataclasses

import torch


@dataclasses.dataclass
class RealBatch:
    teacher_video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]: clean full frame at model size
    student_video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]: warped + corrupted view
    matrices: torch.Tensor  # [B, T, 3, 3]: teacher raster (x, y) -> student raster (x, y)
    weight: torch.Tensor  # [B]: 0 for a bad clip (kept in the batch so ranks stay in step)
    frame_valid: torch.Tensor  # bool [B, T]: False on padded frames (data.pad_short), never supervised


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
        def move(x):
            if x is None:
                return None
            return type(x)(**{k: v.to(device, non_blocking=True) for k, v in dataclasses.asdict(x).items()})

        return Batch(move(self.real), move(self.syn))
