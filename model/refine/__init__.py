"""Full-resolution refinement of a network's tracks by template matching (ZNCC): one concept, used by the
trainer's pseudo-labels, `model.Tracker` and evaluation. `zncc.py` has the method."""

from model.refine.config import CHOICES, KINDS, RefineConfig, as_config
from model.refine.tracking import OnlineRefiner, Refiner, forward_backward, refine_model_tracks
from model.refine.views import pad_views, refine_size, refine_view, smooth, to_gray
from model.refine.zncc import ZnccChain, refine_tracks

__all__ = ["CHOICES", "KINDS", "OnlineRefiner", "RefineConfig", "Refiner", "ZnccChain", "as_config", "forward_backward",
           "pad_views", "refine_model_tracks", "refine_size", "refine_tracks", "refine_view", "smooth",
           "to_gray"]
