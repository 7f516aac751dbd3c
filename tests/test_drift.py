"""Photometric changes over time (augment.drift) and the nuisances of labeled clips (augment.nuisance)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

import augment as A

T, H, W = 6, 24, 32


def _video(seed=0, t=T):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(t, H, W, 3), dtype=np.uint8)


def _reference(video, p: A.DriftParams) -> np.ndarray:
    """The chain of the module docstring, pixel by pixel in float64 with Python's math (no blur, no noise)."""
    out = np.empty(video.shape, np.float64)
    for t in range(len(video)):
        for idx in np.ndindex(video.shape[1:]):
            c = idx[-1]
            x = float(video[t][idx])
            if p.contrast is not None:
                x = (x - 127.5) * p.contrast[t] + 127.5
            if p.gain is not None:
                x = x * p.gain[t] + 255.0 * p.offset[t]
            if p.gamma is not None:
                x = 255.0 * math.pow(min(max(x, 0.0), 255.0) / 255.0, p.gamma[t])
            if p.white_balance is not None:
                x *= p.white_balance[t, c]
            if p.flicker is not None:
                x *= p.flicker[t]
            out[t][idx] = min(max(round(x), 0), 255)
    return out


ALL_TONE = A.DriftConfig(exposure_p=1, contrast_p=1, gamma_p=1, white_balance_p=1, flicker_p=1)


def test_tone_changes_match_an_independent_computation():
    video = _video()
    p = A.sample_drift(np.random.default_rng(3), ALL_TONE, T)
    assert p.gain is not None and p.white_balance.shape == (T, 3) and p.blur_sigma is None
    got = A.apply_drift(video, p).astype(np.float64)
    ref = _reference(video, p)
    assert np.abs(got - ref).max() <= 1  # float32 vs float64 at a rounding boundary
    assert (got == ref).mean() > 0.99


def test_each_frame_gets_its_own_values():
    """Frame t is changed by the values of frame t alone: a one-frame clip of frame t gives the same pixels."""
    video = _video(1)
    p = A.sample_drift(np.random.default_rng(4), ALL_TONE, T)
    whole = A.apply_drift(video, p)
    for t in (0, 3, T - 1):
        one = A.DriftParams(**{k: (None if v is None else v[t:t + 1]) for k, v in dataclasses.asdict(p).items()
                               if k != "noise_seed"})
        assert (A.apply_drift(video[t:t + 1], one)[0] == whole[t]).all()
    assert not (whole[0] == whole[-1]).all()


def test_per_frame_blur_against_scipy_and_a_sharp_frame():
    video = _video(2, t=3)
    sig = np.array([0.0, 1.0, 2.0])
    got = A.apply_drift(video, A.DriftParams(blur_sigma=sig))
    assert (got[0] == video[0]).all()  # sigma below 0.05: untouched
    for t in (1, 2):
        ref = np.stack([gaussian_filter(video[t, ..., c].astype(np.float64), sig[t], mode="reflect", truncate=4.0)
                        for c in range(3)], -1)
        inner = (slice(6, -6), slice(6, -6))  # cv2 and scipy reflect the border differently
        err = np.abs(got[t].astype(np.float64) - np.rint(ref))[inner]
        assert err.max() <= 2 and err.mean() < 0.3
    assert got[2].std() < got[1].std() < video[1].std()


def test_noise_strength_per_frame_and_its_seed():
    flat = np.full((3, 64, 64, 3), 128, np.uint8)
    std = np.array([0.0, 4.0, 12.0])
    p = A.DriftParams(noise_std=std, noise_seed=7)
    out = A.apply_drift(flat, p).astype(np.float64) - 128
    assert (out[0] == 0).all()
    for t in (1, 2):
        assert abs(out[t].std() - std[t]) < 0.05 * std[t] + 0.3
    assert (A.apply_drift(flat, p) == A.apply_drift(flat, p)).all()
    other = A.apply_drift(flat, dataclasses.replace(p, noise_seed=8))
    assert not (other == A.apply_drift(flat, p)).all()


def test_smooth_curve_passes_its_knots_and_stays_in_range():
    rng = np.random.default_rng(0)
    c = A.smooth_curve(rng, 31, 0.5, 2.0, knots=4, log=True)
    knots = np.exp(np.random.default_rng(0).uniform(math.log(0.5), math.log(2.0), size=4))
    assert np.allclose(c[[0, 10, 20, 30]], knots)  # knots at frames 0, 10, 20, 30
    assert c.min() >= 0.5 and c.max() <= 2.0
    # cosine easing: no step larger than the largest knot gap spread over a segment, times pi/2
    assert np.abs(np.diff(c)).max() <= np.abs(np.diff(knots)).max() / 10 * math.pi / 2 + 1e-9
    assert A.smooth_curve(rng, 5, 1.0, 1.0, knots=1).tolist() == [1.0] * 5


def test_sampling_is_reproducible_and_off_draws_nothing():
    cfg = dataclasses.replace(ALL_TONE, blur_p=1, noise_p=1)
    a = A.sample_drift(np.random.default_rng(9), cfg, 12)
    b = A.sample_drift(np.random.default_rng(9), cfg, 12)
    assert a.as_dict() == b.as_dict()
    back = A.DriftParams.from_dict(a.as_dict())
    video = _video(5, t=12)
    assert (A.apply_drift(video, back) == A.apply_drift(video, a)).all()
    rng = np.random.default_rng(1)
    before = rng.bit_generator.state
    p = A.sample_drift(rng, A.DriftConfig(), 12)
    assert not p.any and rng.bit_generator.state == before
    assert A.apply_drift(video, p) is video


def test_student_view_with_drift_is_redrawn_from_its_params():
    cfg = A.AugmentConfig(out_size=(32, 32), drift=A.DriftConfig(exposure_p=1, noise_p=1, blur_p=1))
    pipe = A.ViewPipeline(cfg)
    video = _video(6, t=8)
    view, params = pipe(video, np.random.default_rng(2))
    assert params.drift.gain is not None and params.drift.noise_std is not None
    assert (pipe.apply(video, params) == view).all()
    plain = dataclasses.replace(params, drift=A.DriftParams())
    assert not (plain.render(video) == view).all()


def test_nuisance_is_photometric_and_exact():
    cfg = A.NuisanceConfig(noise_p=1, jpeg_p=1, jpeg_quality=(40, 40), drift=A.DriftConfig(exposure_p=1))
    video = _video(8)
    p = A.sample_nuisance(np.random.default_rng(0), cfg, T)
    out = p.render(video)
    assert out.shape == video.shape and out.dtype == np.uint8
    assert (p.render(video) == out).all()
    # the chain in order: corruptions, changes over time, JPEG
    ref = A.jpeg(A.apply_drift(A.apply_corruptions(video, p.corrupt), p.drift), np.asarray(p.jpeg_quality))
    assert (ref == out).all()
    assert not A.NuisanceConfig().enabled and cfg.enabled


@pytest.mark.parametrize("make, words", [
    (lambda: A.DriftConfig(gain=(0.0, 2.0)), "DriftConfig.gain: must be > 0"),
    (lambda: A.DriftConfig(exposure_p=1.5), "DriftConfig.exposure_p: probability"),
    (lambda: A.DriftConfig(flicker_amp=(0.1, 1.2)), "DriftConfig.flicker_amp: must be < 1"),
    (lambda: A.DriftConfig(contrast=(2.0, 1.0)), "DriftConfig.contrast: must be a finite range"),
    (lambda: A.NuisanceConfig(blur_p=2.0), "NuisanceConfig.blur_p"),
    (lambda: A.AugmentConfig(device="cuda", drift=A.DriftConfig(gamma_p=0.5)), "drift.gamma_p"),
])
def test_bad_settings_name_the_field(make, words):
    with pytest.raises(ValueError, match=words.replace(".", r"\.")):
        make()


def test_yaml_lists_become_tuples():
    d = A.DriftConfig(gain=[0.5, 1.5], knots=[1, 2])
    assert d.gain == (0.5, 1.5) and d.knots == (1, 2)
    n = A.NuisanceConfig(drift={"exposure_p": 1.0, "gain": [0.8, 1.2]})
    assert isinstance(n.drift, A.DriftConfig) and n.drift.gain == (0.8, 1.2)
