"""bootstap: label-free adaptation of TAPNext point trackers (BootsTAP recipe)."""

__version__ = "0.1.0"
