"""The refinement's settings (`pseudo_label.refine`, `eval.refine`, `model.Tracker(refine=...)`)."""

from __future__ import annotations

import dataclasses
from typing import Optional

KINDS = ("none", "zncc")
CHOICES = ("none", "zncc", "zncc+lk")  # what a tracker or an evaluation takes: zncc+lk adds the Lucas-Kanade candidate


@dataclasses.dataclass
class RefineConfig:
    kind: str = "none"  # none | zncc
    size: int = 256  # long side of the frames it matches on (never above the source's)
    template: int = 21  # template side, pixels at `size` (odd)
    radius: int = 10  # search radius around each centre, pixels at `size`
    min_score: float = 0.5  # best ZNCC below this: the network's point is kept
    # the Gaussian sigma (px at `size`) the frames are smoothed by before matching; 0: none. Under sensor noise a
    # true match scores far higher on smoothed frames (noise set +3.7 AJ, clean -0.1: docs/results.md §5.10)
    smooth: float = 0.6
    lk_iters: int = 1  # Gauss-Newton steps of the final sub-pixel fit (0: the parabola alone)
    # a match may lie past the frame's edge while this share of the template lies inside (scored on the overlap),
    # so a chain follows its point out of the frame; there the point is occluded. None: matches stay inside
    min_overlap: Optional[float] = 0.15
    candidates: str = "none"  # none | lk: Lucas-Kanade's track too, the better match per frame (refine/choice.py)
    # a tracker's point whose match scores below this is reported occluded, not guessed (None: the network's
    # call stands); pseudo-labels use their own score filter (pseudo_label.frame_min_score)
    occlude_below: Optional[float] = 0.5
    # and a point whose match scores at least this is reported visible, whatever the network says (None: the
    # network's call stands there); on the held-out sets +0.2 to +1.4 AJ refined, blur -0.1 (docs/results.md §5.8)
    visible_above: Optional[float] = 0.9

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"refine.kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.template < 3 or self.template % 2 == 0:
            raise ValueError(f"refine.template must be odd and >= 3, got {self.template}")
        if not 0.0 <= self.smooth <= 8.0:
            raise ValueError(f"refine.smooth must lie in [0, 8] (a Gaussian sigma in px; 0: none), got {self.smooth}")
        if self.radius < 1:
            raise ValueError(f"refine.radius must be >= 1, got {self.radius}")
        if self.size < 16:
            raise ValueError(f"refine.size must be >= 16, got {self.size}")
        if not -1.0 <= self.min_score <= 1.0:
            raise ValueError(f"refine.min_score must lie in [-1, 1], got {self.min_score}")
        if self.candidates not in ("none", "lk"):
            raise ValueError(f"refine.candidates must be none or lk, got {self.candidates!r}")
        if self.occlude_below is not None and not -1.0 <= self.occlude_below <= 1.0:
            raise ValueError(f"refine.occlude_below must lie in [-1, 1] or be None, got {self.occlude_below}")
        if self.visible_above is not None and not -1.0 <= self.visible_above <= 1.0:
            raise ValueError(f"refine.visible_above must lie in [-1, 1] or be None, got {self.visible_above}")
        if self.min_overlap is not None and not 0.0 < self.min_overlap <= 1.0:
            raise ValueError(f"refine.min_overlap must lie in (0, 1] or be None, got {self.min_overlap}")
        if self.lk_iters < 0:
            raise ValueError(f"refine.lk_iters must be >= 0, got {self.lk_iters}")

    def occluded(self, visible, score, xy=None, size=None):
        """visible (bool array) with the points whose match was lost (score < occlude_below) turned occluded and
        those matched at least visible_above turned visible; a nan score (before a query frame, no match made)
        keeps the network's call. With xy [..., 2] (x, y) and size (h, w) of the frames: a point outside them
        is occluded, whatever its match."""
        if self.occlude_below is not None:
            visible = visible & ~(score < self.occlude_below)
        if self.visible_above is not None:
            visible = visible | (score >= self.visible_above)
        if xy is not None:
            h, w = size
            visible = visible & (xy[..., 0] >= 0) & (xy[..., 0] < w) & (xy[..., 1] >= 0) & (xy[..., 1] < h)
        return visible

    @property
    def enabled(self) -> bool:
        return self.kind != "none"


def as_config(refine: "RefineConfig | str | None") -> RefineConfig:
    """A RefineConfig from None, one of CHOICES ("zncc+lk": with the Lucas-Kanade candidate), or itself."""
    if refine is None:
        return RefineConfig()
    if isinstance(refine, RefineConfig):
        return refine
    if str(refine) not in CHOICES:
        raise ValueError(f"refine must be one of {', '.join(CHOICES)}, got {refine!r}")
    kind, _, cand = str(refine).partition("+")
    return RefineConfig(kind=kind, candidates=cand or "none")
