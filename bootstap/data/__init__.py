"""Training video in: real unlabeled clips (files, shards, MCAP) and labeled synthetic clips."""

from bootstap.data.core.types import Clip, ClipSampling, ClipSource, LabeledClip, SkipLog

__all__ = ["Clip", "ClipSampling", "ClipSource", "LabeledClip", "SkipLog"]
