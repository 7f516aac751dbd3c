"""The TAPNext network, its checkpoint I/O, and a tracker for people."""

from model.checkpoint import export_checkpoint, load_checkpoint
from model.heads import tracker_certainty, visibility
from model.online import OnlineSession, StepResult
from model.tapnext import TAPNext, TAPNextConfig, TAPNextTrackingState
from model.tracker import Tracker, TrackResult

__all__ = ["OnlineSession", "StepResult", "TAPNext", "TAPNextConfig", "TAPNextTrackingState", "Tracker", "TrackResult",
           "export_checkpoint", "load_checkpoint", "tracker_certainty", "visibility"]
