"""The checkpoints that ship with the project, and the default model when none is given."""

from __future__ import annotations

import logging
from pathlib import Path

from model.tapnext import TAPNext, TAPNextConfig

log = logging.getLogger(__name__)

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SMALL_SYNTHETIC = WEIGHTS_DIR / "small-synthetic.pt"
SMALL_FINETUNED = WEIGHTS_DIR / "small-finetuned-real.pt"

# The size of the bundled small model (and of the random fallback when it is absent).
SMALL_CONFIG = TAPNextConfig(image_size=(64, 64), width=128, patch_size=(8, 8), num_heads=4, lru_width=256,
                             depth=4)


def load_model(checkpoint: str | Path | None = None, **overrides) -> tuple[TAPNext, str]:
    """(model, description). No checkpoint: the bundled small model, or, when it is absent,
    a randomly initialised small model with a loud warning."""
    from model.checkpoint import load_checkpoint

    if checkpoint:
        return load_checkpoint(checkpoint, **overrides), str(checkpoint)
    if SMALL_SYNTHETIC.is_file():
        log.info("no checkpoint given: using the bundled small model %s", SMALL_SYNTHETIC)
        return load_checkpoint(SMALL_SYNTHETIC, **overrides), str(SMALL_SYNTHETIC)
    log.warning("no checkpoint given and the bundled model %s is absent: using a RANDOMLY INITIALISED small "
                "TAPNext; its tracks are meaningless until it is trained", SMALL_SYNTHETIC)
    cfg = TAPNextConfig(**{**SMALL_CONFIG.__dict__, **overrides})
    return cfg.build(), "random-init small model"
