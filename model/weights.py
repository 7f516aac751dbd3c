"""The checkpoints that ship with the project, and the default model when none is given."""

from __future__ import annotations

import logging
from pathlib import Path

from model.checkpoint import BUNDLED, DEFAULT_WEIGHTS, WEIGHTS_DIR, load_checkpoint, resolve  # noqa: F401
from model.tapnext import TAPNext, TAPNextConfig

log = logging.getLogger(__name__)

SMALL_SYNTHETIC = WEIGHTS_DIR / "small-synthetic.pt"  # generator pretraining: static-level (README model card)
SMALL_FINETUNED = WEIGHTS_DIR / "small-finetuned-real.pt"  # its BootsTAP finetune: no better
EGO_SMALL = WEIGHTS_DIR / "ego-small.pt"  # camera-motion pretraining (experiment=pretrain_ego)
EGO_ROBUST = WEIGHTS_DIR / "ego-robust.pt"  # ego-small under camera nuisances, clips up to 96 frames (pretrain_robust)
EGO_LONG = WEIGHTS_DIR / "ego-long.pt"  # ego-robust on camera paths of 24-192 frames, in windows (pretrain_long + long_mix)
EGO_ADAPTED = WEIGHTS_DIR / "ego-small-adapted.pt"  # ego-small's BootsTAP finetune on unlabeled nuisance logs
DEFAULT = DEFAULT_WEIGHTS  # what runs when no checkpoint is given: ego-long.pt (docs/results.md §6.10)

# The size of the bundled small model (and of the random fallback when it is absent).
SMALL_CONFIG = TAPNextConfig(image_size=(64, 64), width=128, patch_size=(8, 8), num_heads=4, lru_width=256,
                             depth=4)


def load_model(checkpoint: str | Path | None = None, **overrides) -> tuple[TAPNext, str]:
    """(model, description), for the commands, which say what they loaded: `model.load_checkpoint`, except
    that with no checkpoint and no bundled file it falls back to a randomly initialised small model, loudly."""
    if checkpoint:
        checkpoint = resolve(checkpoint)
        return load_checkpoint(checkpoint, **overrides), str(checkpoint)
    if DEFAULT.is_file():
        log.info("no checkpoint given: using the bundled small model %s", DEFAULT)
        return load_checkpoint(DEFAULT, **overrides), str(DEFAULT)
    log.warning("no checkpoint given and the bundled model %s is absent: using a RANDOMLY INITIALISED small "
                "TAPNext; its tracks are meaningless until it is trained", DEFAULT)
    cfg = TAPNextConfig(**{**SMALL_CONFIG.__dict__, **overrides})
    return cfg.build(), "random-init small model"
