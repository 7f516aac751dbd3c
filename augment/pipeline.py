"""The student view: affine warp + optional corruptions and changes over time + JPEG, with its parameters for labels.

    pipe = ViewPipeline(AugmentConfig())
    view, params = pipe(video, rng)                 # uint8 [T, h, w, 3], ViewParams
    tracks_v, occ_v = params.map_tracks(tracks, occluded, margin=1.0)
    assert (pipe.apply(video, params) == view).all()

Tracks are (x, y) raster points of the source video, [N, T, 2]; pass `source_size=(256, 256)`
to map_tracks when they are in the teacher's full-frame-resized view instead.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .affine import Size, inside_view, invert_affine, resize_matrix, sample_affine, sample_affine_path, warp_points
from .config import AugmentConfig
from .corrupt import CorruptParams, sample_corruptions
from .drift import DriftParams, sample_drift
from .nuisance import render_photometric, sample_jpeg
from .warp import warp_video


@dataclasses.dataclass
class ViewParams:
    """Everything that defines one student view, enough to map labels and to redraw it."""

    matrices: np.ndarray  # float64 (T, 3, 3): source raster (x, y) -> view raster (x, y), per frame
    in_size: Size  # (H, W) of the source video
    out_size: Size  # (h, w) of the view
    jpeg_quality: np.ndarray | None = None  # int (T,), None = no JPEG
    corrupt: CorruptParams = dataclasses.field(default_factory=CorruptParams)
    antialias: bool = True
    drift: DriftParams = dataclasses.field(default_factory=DriftParams)  # changes over the clip (augment.drift)

    @property
    def num_frames(self) -> int:
        return len(self.matrices)

    def matrices_from(self, source_size: Size | None = None) -> np.ndarray:
        """(T, 3, 3) maps into the view from the source, or from its full-frame resize to source_size."""
        if source_size is None or tuple(source_size) == tuple(self.in_size):
            return self.matrices
        return self.matrices @ invert_affine(resize_matrix(self.in_size, source_size))

    def map_points(self, points: Any, source_size: Size | None = None) -> Any:
        """Source (x, y) points [..., T, 2] -> view coordinates (frame t through matrix t)."""
        return warp_points(points, self.matrices_from(source_size))

    def unmap_points(self, points: Any, source_size: Size | None = None) -> Any:
        """View (x, y) points [..., T, 2] -> source coordinates."""
        return warp_points(points, invert_affine(self.matrices_from(source_size)))

    def map_tracks(
        self,
        tracks_xy: Any,
        occluded: Any,
        margin: float = 0.0,
        source_size: Size | None = None,
    ) -> tuple[Any, Any]:
        """Map tracks [N, T, 2] and occlusion [N, T] into the view.

        Points outside [margin, w - margin) x [margin, h - margin) (or NaN) become occluded;
        their coordinates are mapped like any other, never clipped.
        """
        if tracks_xy.shape[-2] != self.num_frames or tracks_xy.shape[:-1] != occluded.shape:
            raise ValueError(
                f"tracks {tuple(tracks_xy.shape)} / occluded {tuple(occluded.shape)} do not match "
                f"{self.num_frames} frames"
            )
        mapped = self.map_points(tracks_xy, source_size)
        return mapped, occluded | ~inside_view(mapped, self.out_size, margin)


    def render(self, video: np.ndarray) -> np.ndarray:
        """The view of `video` (uint8 [T, H, W, 3]): warp, corruptions, changes over time, JPEG; deterministic."""
        video = np.asarray(video)
        if video.dtype != np.uint8 or video.ndim != 4 or video.shape[-1] != 3:
            raise ValueError(f"video must be uint8 [T, H, W, 3], got {video.dtype} {video.shape}")
        if tuple(video.shape[1:3]) != tuple(self.in_size) or len(video) != self.num_frames:
            raise ValueError(f"video {video.shape} does not match params ({self.num_frames}, {self.in_size})")
        view = warp_video(video, self.matrices, self.out_size, antialias=self.antialias)
        return render_photometric(view, self.corrupt, self.drift, self.jpeg_quality)


class ViewPipeline:
    """Samples and applies student views according to an AugmentConfig."""

    def __init__(self, cfg: AugmentConfig) -> None:
        cfg.validate()
        self.cfg = cfg

    def sample(self, rng: np.random.Generator, in_size: Size, num_frames: int) -> ViewParams:
        """Draw the parameters of one view of a clip [num_frames, *in_size, 3]."""
        cfg = self.cfg
        in_size = (int(in_size[0]), int(in_size[1]))
        out_size = tuple(cfg.out_size)
        if not cfg.enabled:
            mats = np.broadcast_to(resize_matrix(in_size, out_size), (num_frames, 3, 3)).copy()
            return ViewParams(mats, in_size, out_size, antialias=cfg.antialias)
        if cfg.time_varying:
            mats = sample_affine_path(
                rng, in_size, out_size, num_frames, drift=cfg.path_drift, zoom=cfg.path_zoom, **cfg.affine_ranges()
            )
        else:
            m = sample_affine(rng, in_size, out_size, **cfg.affine_ranges())
            mats = np.broadcast_to(m, (num_frames, 3, 3)).copy()
        quality = sample_jpeg(rng, cfg, num_frames)
        corrupt = sample_corruptions(rng, cfg)
        drift = sample_drift(rng, cfg.drift, num_frames)  # draws nothing when augment.drift is off
        return ViewParams(mats, in_size, out_size, quality, corrupt, cfg.antialias, drift)

    def apply(self, video: np.ndarray, params: ViewParams) -> np.ndarray:
        """Render the view described by params; deterministic (bit-exact on one machine)."""
        return params.render(video)

    def __call__(self, video: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, ViewParams]:
        params = self.sample(rng, video.shape[1:3], len(video))
        return self.apply(video, params), params
