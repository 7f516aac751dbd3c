"""augment: JPEG, corruptions, AugmentConfig validation and YAMLs, and the ViewPipeline."""

from __future__ import annotations

import dataclasses
import io
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from PIL import Image

import augment as A

sys.path.insert(0, str(Path(__file__).parent))
from test_augment_blobs import centroids, render_blob_video, well_inside  # noqa: E402

CONF = Path(__file__).resolve().parents[1] / "conf" / "augment"


def _texture(rng, t=4, size=(120, 160)):
    """A natural-ish uint8 video: smooth colour fields plus fine detail."""
    h, w = size
    low = rng.random((t, h // 8, w // 8, 3)).astype(np.float32)
    frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_CUBIC) for f in low]) * 200
    frames += rng.random((t, h, w, 3)).astype(np.float32) * 55
    return np.clip(frames, 0, 255).astype(np.uint8)


def _psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return 10 * np.log10(255.0**2 / mse)


# --------------------------------------------------------------------------- JPEG


def test_jpeg_deterministic_and_quality_draws():
    rng = np.random.default_rng(0)
    video = _texture(rng, t=6)
    a = A.jpeg(video, (15, 95), np.random.default_rng(42))
    b = A.jpeg(video, (15, 95), np.random.default_rng(42))
    assert np.array_equal(a, b) and not np.array_equal(a, video)
    q_clip = A.sample_quality(np.random.default_rng(1), (15, 95), 6)
    q_frame = A.sample_quality(np.random.default_rng(1), (15, 95), 48, per_frame=True)
    assert len(set(q_clip.tolist())) == 1 and len(set(q_frame.tolist())) > 10
    many = A.sample_quality(np.random.default_rng(2), (15, 95), 5000, per_frame=True)
    assert many.min() == 15 and many.max() == 95  # inclusive range
    assert np.array_equal(A.jpeg(video, 37), A.jpeg(video, np.full(6, 37)))
    with pytest.raises(ValueError):
        A.sample_quality(None, (90, 10), 3)


def test_jpeg_psnr_falls_with_quality_and_matches_pil():
    video = _texture(np.random.default_rng(3), t=3)
    psnr = []
    for q in (95, 75, 50, 25, 10):
        out = A.jpeg(video, q)
        psnr.append(np.mean([_psnr(out[t], video[t]) for t in range(len(video))]))
        # an independent encoder at the same quality gives about the same distortion
        pil = []
        for f in video:
            buf = io.BytesIO()
            Image.fromarray(f).save(buf, format="JPEG", quality=q)
            pil.append(_psnr(np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB")), f))
        assert abs(psnr[-1] - np.mean(pil)) < 1.0, (q, psnr[-1], np.mean(pil))
    assert all(a > b for a, b in zip(psnr, psnr[1:])), psnr
    assert psnr[0] - psnr[-1] > 3


def test_jpeg_keeps_rgb_order():
    video = np.zeros((1, 32, 32, 3), np.uint8)
    video[..., 0] = 230  # red
    video[..., 2] = 20
    out = A.jpeg(video, 90)[0].astype(int)
    assert abs(out[..., 0].mean() - 230) < 3 and abs(out[..., 2].mean() - 20) < 3 and out[..., 1].mean() < 5


def test_jpeg_torch_cpu_matches_cv2_distortion():
    torch = pytest.importorskip("torch")
    video = _texture(np.random.default_rng(4), t=4)
    out = A.jpeg_torch(torch.from_numpy(video), [20, 20, 80, 80]).numpy()
    ref = A.jpeg(video, np.array([20, 20, 80, 80]))
    for t in range(4):
        assert abs(_psnr(out[t], video[t]) - _psnr(ref[t], video[t])) < 1.0


# --------------------------------------------------------------------------- corruptions


def test_corruptions_exact_on_flat_images():
    flat = np.full((2, 64, 64, 3), 100, np.uint8)
    # brightness: flat image, contrast about the mean is a no-op, shift is 255 * b
    out = A.apply_corruptions(flat, A.CorruptParams(contrast=1.3, brightness=0.1))
    assert (out == 126).all()  # 100 + 25.5, rounded half to even
    # contrast about the clip mean
    two = np.concatenate([np.full((1, 8, 8, 3), 50, np.uint8), np.full((1, 8, 8, 3), 150, np.uint8)])
    out = A.apply_corruptions(two, A.CorruptParams(contrast=1.5, brightness=0.0))
    assert (out[0] == 25).all() and (out[1] == 175).all()
    # saturation 0 -> grey by the Rec.601 luma weights
    rgb = np.zeros((1, 4, 4, 3), np.uint8)
    rgb[..., :] = (200, 100, 50)
    out = A.apply_corruptions(rgb, A.CorruptParams(saturation=0.0))
    assert (out == round(0.299 * 200 + 0.587 * 100 + 0.114 * 50)).all()
    out = A.apply_corruptions(rgb, A.CorruptParams(channel_gain=(0.5, 1.0, 1.2)))
    assert (out[..., 0] == 100).all() and (out[..., 1] == 100).all() and (out[..., 2] == 60).all()
    # noise: the measured std is the recorded one, and the seed fixes the field
    grey = np.full((4, 64, 64, 3), 128, np.uint8)
    p = A.CorruptParams(noise_std=6.0, noise_seed=123)
    n1, n2 = A.apply_corruptions(grey, p), A.apply_corruptions(grey, p)
    assert np.array_equal(n1, n2)
    assert abs((n1.astype(float) - 128).std() - 6.0) < 0.15
    # blur: a Gaussian of the recorded sigma (compare with cv2 directly)
    img = _texture(np.random.default_rng(5), t=1)
    out = A.apply_corruptions(img, A.CorruptParams(blur_sigma=1.2))
    assert np.array_equal(out[0], cv2.GaussianBlur(img[0], (0, 0), 1.2, borderType=cv2.BORDER_REFLECT))


def test_sample_corruptions_off_by_default_and_seeded():
    cfg = A.AugmentConfig()
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert not A.sample_corruptions(rng, cfg).any
    assert rng.bit_generator.state == state  # disabled corruptions draw nothing
    strong = A.AugmentConfig(blur_p=1, noise_p=1, color_p=1, brightness_p=1)
    a = A.sample_corruptions(np.random.default_rng(9), strong)
    b = A.sample_corruptions(np.random.default_rng(9), strong)
    assert a == b and a.blur_sigma is not None and a.noise_seed is not None and a.channel_gain is not None
    assert 0.3 <= a.blur_sigma <= 1.5 and 1.0 <= a.noise_std <= 8.0 and 0.75 <= a.contrast <= 1.33


# --------------------------------------------------------------------------- config


BAD = [
    ("crop_area", (0.8, 0.5)),
    ("crop_area", (0.5, 1.2)),
    ("crop_area", (0.0, 1.0)),
    ("aspect", (2.0, 0.5)),
    ("aspect", (-1.0, 2.0)),
    ("zoom_out", 0.9),
    ("zoom_out_p", 1.5),
    ("rotation_deg", -5.0),
    ("hflip_p", -0.1),
    ("path_drift", -0.1),
    ("path_zoom", -1.0),
    ("jpeg_p", 2.0),
    ("jpeg_quality", (95, 15)),
    ("jpeg_quality", (0, 50)),
    ("jpeg_quality", (10, 101)),
    ("blur_p", 1.01),
    ("blur_sigma", (0.0, 1.0)),
    ("noise_p", -1.0),
    ("noise_std", (3.0, 1.0)),
    ("color_p", 7.0),
    ("saturation", (-0.5, 1.0)),
    ("channel_gain", (0.0, 1.1)),
    ("brightness_p", -0.5),
    ("brightness", (-2.0, 0.1)),
    ("contrast", (1.2, 0.8)),
    ("out_size", (0, 256)),
    ("out_size", (256,)),
    ("rotation_deg", float("nan")),
]


@pytest.mark.parametrize("name,value", BAD, ids=[f"{n}={v}" for n, v in BAD])
def test_config_rejects_invalid_values(name, value):
    with pytest.raises(ValueError, match=rf"AugmentConfig\.{name}\b"):
        A.AugmentConfig(**{name: value})
    cfg = A.AugmentConfig()
    setattr(cfg, name, value)
    with pytest.raises(ValueError, match=rf"AugmentConfig\.{name}\b"):
        A.ViewPipeline(cfg)  # a config mutated after construction is re-checked


def _yaml_fields(name: str) -> dict:
    """The group file's values (its Hydra `defaults` list names the schema, not a field)."""
    data = yaml.safe_load((CONF / f"{name}.yaml").read_text())
    assert data.pop("defaults") == ["augment_schema", "_self_"]
    return data


def test_config_accepts_lists_and_yamls_match_the_schema():
    cfg = A.AugmentConfig(crop_area=[0.4, 0.9], out_size=[128, 192])
    assert cfg.crop_area == (0.4, 0.9) and cfg.out_size == (128, 192)
    fields = {f.name for f in dataclasses.fields(A.AugmentConfig)}
    for name in ("default", "none", "strong"):
        data = _yaml_fields(name)
        assert set(data) <= fields, set(data) - fields
        A.AugmentConfig(**data)
    default = A.AugmentConfig(**_yaml_fields("default"))
    assert default == A.AugmentConfig()  # default.yaml is exactly the dataclass defaults
    assert not A.AugmentConfig(**_yaml_fields("none")).enabled
    strong = A.AugmentConfig(**_yaml_fields("strong"))
    assert strong.time_varying and strong.rotation_deg > 0 and strong.zoom_out > 1 and strong.hflip_p > 0
    assert strong.blur_p > 0 and strong.noise_p > 0 and strong.color_p > 0


def test_yamls_validate_as_structured_config():
    oc = pytest.importorskip("omegaconf")
    schema = oc.OmegaConf.structured(A.AugmentConfig)
    for name in ("default", "none", "strong"):
        merged = oc.OmegaConf.merge(schema, _yaml_fields(name))
        obj = oc.OmegaConf.to_object(merged)
        assert isinstance(obj, A.AugmentConfig) and isinstance(obj.crop_area, tuple)
    with pytest.raises(Exception):
        oc.OmegaConf.merge(schema, {"crop_areaa": [0.1, 0.2]})  # typo
    with pytest.raises(ValueError, match="crop_area"):
        oc.OmegaConf.to_object(oc.OmegaConf.merge(schema, {"crop_area": [0.9, 0.1]}))


# --------------------------------------------------------------------------- pipeline


STRONG_YAML = CONF / "strong.yaml"


def _strong() -> A.AugmentConfig:
    return A.AugmentConfig(**_yaml_fields("strong"))


@pytest.mark.parametrize("cfg_name", ["default", "strong", "none"])
def test_pipeline_apply_reproduces_view_exactly(cfg_name):
    cfg = A.AugmentConfig(**_yaml_fields(cfg_name))
    if cfg_name == "strong":
        cfg = dataclasses.replace(cfg, blur_p=1.0, noise_p=1.0, color_p=1.0, brightness_p=1.0)
    pipe = A.ViewPipeline(cfg)
    video = _texture(np.random.default_rng(6), t=8, size=(180, 320))
    view, params = pipe(video, np.random.default_rng(11))
    assert view.shape == (8, 256, 256, 3) and view.dtype == np.uint8
    assert params.matrices.shape == (8, 3, 3) and params.in_size == (180, 320) and params.out_size == (256, 256)
    assert np.array_equal(pipe.apply(video, params), view)
    again, params2 = pipe(video, np.random.default_rng(11))
    assert np.array_equal(again, view) and np.array_equal(params2.matrices, params.matrices)
    if cfg_name != "none":
        other, _ = pipe(video, np.random.default_rng(12))
        assert not np.array_equal(other, view)
        assert params.jpeg_quality is not None and params.jpeg_quality.min() >= 15
    if cfg_name == "strong":
        assert params.corrupt.any and not np.allclose(params.matrices[0], params.matrices[-1])
        assert len(set(params.jpeg_quality.tolist())) > 1


def test_disabled_pipeline_is_a_plain_resize():
    video = _texture(np.random.default_rng(7), t=3, size=(300, 400))
    pipe = A.ViewPipeline(A.AugmentConfig(enabled=False))
    view, params = pipe(video, np.random.default_rng(0))
    np.testing.assert_allclose(params.matrices, np.broadcast_to(np.diag([256 / 400, 256 / 300, 1.0]), (3, 3, 3)))
    assert params.jpeg_quality is None and not params.corrupt.any
    for t in range(3):  # the shrinking full-frame resize is exactly cv2's area resize
        assert np.array_equal(view[t], cv2.resize(video[t], (256, 256), interpolation=cv2.INTER_AREA))
    tracks = np.random.default_rng(1).uniform(0, 300, size=(5, 3, 2)).astype(np.float32)
    mapped, occ = params.map_tracks(tracks, np.zeros((5, 3), bool))
    assert mapped.dtype == np.float32
    np.testing.assert_allclose(mapped, tracks * [256 / 400, 256 / 300], rtol=1e-6)
    assert not occ.any()
    # a resize that enlarges one axis and shrinks the other: no dark rim, no padding
    flat = np.full((2, 180, 320, 3), 200, np.uint8)
    assert (pipe(flat, np.random.default_rng(0))[0] == 200).all()


def test_map_tracks_marks_outside_occluded_and_never_clips():
    rng = np.random.default_rng(8)
    T, N, H, W = 10, 200, 240, 400
    pipe = A.ViewPipeline(dataclasses.replace(_strong(), crop_area=(0.3, 0.5)))
    params = pipe.sample(rng, (H, W), T)
    tracks = np.stack([rng.uniform(-20, W + 20, (N, T)), rng.uniform(-20, H + 20, (N, T))], -1)
    tracks[0, 3] = np.nan
    occluded = rng.random((N, T)) < 0.2
    mapped, occ = params.map_tracks(tracks, occluded, margin=1.0)
    # independent evaluation: explicit per-frame affine arithmetic
    m = params.matrices
    ex = m[None, :, 0, 0] * tracks[..., 0] + m[None, :, 0, 1] * tracks[..., 1] + m[None, :, 0, 2]
    ey = m[None, :, 1, 0] * tracks[..., 0] + m[None, :, 1, 1] * tracks[..., 1] + m[None, :, 1, 2]
    np.testing.assert_allclose(mapped[..., 0], ex, atol=1e-9)
    np.testing.assert_allclose(mapped[..., 1], ey, atol=1e-9)
    outside = ~((ex >= 1) & (ex < 255) & (ey >= 1) & (ey < 255))
    np.testing.assert_array_equal(occ, occluded | outside)
    assert outside.mean() > 0.3 and (ex < -5).any() and (ex > 260).any()  # kept, not clipped
    assert occ[0, 3] and not occluded[~outside].all()
    np.testing.assert_allclose(params.unmap_points(mapped), tracks, atol=1e-6)
    with pytest.raises(ValueError):
        params.map_tracks(tracks[:, :5], occluded[:, :5])


def test_map_tracks_from_teacher_view():
    params = A.ViewPipeline(_strong()).sample(np.random.default_rng(9), (240, 400), 6)
    tracks = np.random.default_rng(10).uniform(0, 240, size=(20, 6, 2))
    teacher = tracks * [256 / 400, 256 / 240]  # the same points in the 256x256 full-frame resize
    a, occ_a = params.map_tracks(tracks, np.zeros((20, 6), bool))
    b, occ_b = params.map_tracks(teacher, np.zeros((20, 6), bool), source_size=(256, 256))
    np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_array_equal(occ_a, occ_b)


def test_pipeline_labels_follow_the_pixels():
    """End to end: a moving blob through the strong pipeline lands where map_tracks says."""
    rng = np.random.default_rng(11)
    T, H, W, sigma = 24, 240, 400, 3.0
    cfg = dataclasses.replace(_strong(), jpeg_quality=(90, 95), blur_p=0.0, noise_p=0.0, brightness_p=0.0, crop_area=(0.6, 1.0)
    )
    pipe = A.ViewPipeline(cfg)
    errs = []
    for _ in range(6):
        start, end = rng.uniform([40, 40], [W - 40, H - 40]), rng.uniform([40, 40], [W - 40, H - 40])
        track = start + np.linspace(0, 1, T)[:, None] * (end - start)  # [T, 2]
        video = render_blob_video((H, W), track, sigma)
        view, params = pipe(video, rng)
        mapped, occ = params.map_tracks(track[None], np.zeros((1, T), bool))
        ok = well_inside(mapped[0], params.matrices, sigma, params.out_size) & ~occ[0]
        if ok.any():
            # colour jitter scales intensities, JPEG adds a little noise: both keep the centroid
            errs.append(np.linalg.norm(centroids(view[ok]) - mapped[0, ok], axis=-1))
    e = np.concatenate(errs)
    assert len(e) > 40 and e.max() < 0.25, (len(e), e.max())
