"""The TAPNext network, its checkpoint I/O, and a tracker for people."""

from model.heads import tracker_certainty, visibility
from model.tapnext import TAPNext, TAPNextConfig, TAPNextTrackingState

__all__ = ["TAPNext", "TAPNextConfig", "TAPNextTrackingState", "tracker_certainty", "visibility"]
