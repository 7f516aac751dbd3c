"""Student views for BootsTAP: affine warps with exact label geometry, JPEG, other corruptions and photometric changes over time.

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
from .drift import DriftConfig, DriftParams, apply_drift, sample_drift, smooth_curve
from .jpeg import jpeg, jpeg_frame, jpeg_torch, sample_quality
from .nuisance import NuisanceConfig, NuisanceParams, render_photometric, sample_nuisance
from .pipeline import ViewParams, ViewPipeline
from .warp import antialias_size, warp_frame, warp_video, warp_video_torch

__all__ = [
    "AugmentConfig",
    "Box",
    "CorruptParams",
    "DriftConfig",
    "DriftParams",
    "NuisanceConfig",
    "NuisanceParams",
    "ViewParams",
    "ViewPipeline",
    "antialias_size",
    "apply_corruptions",
    "apply_drift",
    "box_matrix",
    "crop_matrix",
    "homogeneous_points",
    "inside_view",
    "invert_affine",
    "jpeg",
    "jpeg_frame",
    "jpeg_torch",
    "render_photometric",
    "resize_matrix",
    "rotation_matrix",
    "sample_affine",
    "sample_affine_path",
    "sample_box",
    "sample_corruptions",
    "sample_drift",
    "sample_nuisance",
    "sample_quality",
    "sample_similarity_path",
    "scale_matrix",
    "similarity_matrix",
    "smooth_curve",
    "translate_matrix",
    "unwarp_points",
    "warp_frame",
    "warp_points",
    "warp_video",
    "warp_video_torch",
]
