"""Student views for BootsTAP: affine warps with exact label geometry, JPEG and other corruptions.

Raster coordinates throughout (pixel i spans [i, i+1), centre i + 0.5); sizes are (height,
width); a 3x3 matrix maps homogeneous input raster (x, y, 1) to output raster points.
"""

from .affine import (
    Box,
    box_matrix,
    crop_matrix,
    homogeneous_points,
    inside_view,
    invert_affine,
    resize_matrix,
    rotation_matrix,
    sample_affine,
    sample_affine_path,
    sample_box,
    sample_similarity_path,
    scale_matrix,
    similarity_matrix,
    translate_matrix,
    unwarp_points,
    warp_points,
)
from .config import AugmentConfig
from .corrupt import CorruptParams, apply_corruptions, sample_corruptions
from .jpeg import jpeg, jpeg_frame, jpeg_torch, sample_quality
from .pipeline import ViewParams, ViewPipeline
from .warp import antialias_size, warp_frame, warp_video, warp_video_torch

__all__ = [
    "AugmentConfig",
    "Box",
    "CorruptParams",
    "ViewParams",
    "ViewPipeline",
    "antialias_size",
    "apply_corruptions",
    "box_matrix",
    "crop_matrix",
    "homogeneous_points",
    "inside_view",
    "invert_affine",
    "jpeg",
    "jpeg_frame",
    "jpeg_torch",
    "resize_matrix",
    "rotation_matrix",
    "sample_affine",
    "sample_affine_path",
    "sample_box",
    "sample_corruptions",
    "sample_quality",
    "sample_similarity_path",
    "scale_matrix",
    "similarity_matrix",
    "translate_matrix",
    "unwarp_points",
    "warp_frame",
    "warp_points",
    "warp_video",
    "warp_video_torch",
]
