"""Named camera conditions for labeled evaluation sets and recorded logs (`scripts/make_real_texture_set.py
--nuisance`, `scripts/make_ego_mcap.py --nuisance`): what a camera does to the image, apart from the motion.

Their ranges are fixed here, apart from any training preset's (conf/experiment/*): what is scored is a
camera's conditions, not the training distribution. `MOTION_BLUR` names the conditions that also turn on
the camera's own motion blur (RealTextureConfig.motion_blur).
"""

from __future__ import annotations

import dataclasses

from augment import DriftConfig, NuisanceConfig

EVAL_DRIFT = DriftConfig(exposure_p=1.0, gain=(0.5, 1.8), offset=(-0.08, 0.08), contrast_p=1.0,
                         contrast=(0.6, 1.5), knots=(2, 3))

NUISANCES = {
    "clean": NuisanceConfig(),
    # motion blur (MOTION_BLUR) and defocus: sigma 2-4 px at 256² is 0.5-1 px in a 64² model's input
    "blur": NuisanceConfig(blur_p=1.0, blur_sigma=(2.0, 4.0)),
    "noise": NuisanceConfig(noise_p=1.0, noise_std=(4.0, 10.0)),
    "jpeg": NuisanceConfig(jpeg_p=1.0, jpeg_quality=(20, 50)),
    "drift": NuisanceConfig(drift=EVAL_DRIFT),  # exposure and contrast drifting over the clip
    # every one of them, plus gamma and white-balance drift: the adaptation test's target domain
    "all": NuisanceConfig(noise_p=1.0, noise_std=(3.0, 8.0), jpeg_p=1.0, jpeg_quality=(25, 60),
                          drift=dataclasses.replace(EVAL_DRIFT, gamma_p=0.5, gamma=(0.75, 1.33),
                                                    white_balance_p=0.5, white_balance=(0.85, 1.18))),
}
MOTION_BLUR = frozenset({"blur", "all"})
