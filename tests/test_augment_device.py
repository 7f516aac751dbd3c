"""augment.device=cuda: the deferred student view (source crop + parameters, rendered in torch)
against the data-path view (numpy/cv2) on the same parameters, and the labels it carries."""

import dataclasses
import logging

import numpy as np
import pytest
import torch

from augment import AugmentConfig, ViewPipeline, jpeg, warp_video_torch
from augment.device_view import crop_box, render_views, view_crop
from bootstap.data.labeled.synthetic import generate_video, target_domain_config
from bootstap.train.feed.batch_types import Batch
from bootstap.train.feed.batches import BatchMaker, prepare_real
from bootstap.train.feed.device_views import prepare_real_deferred, render_student_views
from bootstap.train.train_config import DataConf
from model.frames import from_model_range

OUT = (64, 64)
# a shrinking, rotating, zooming-out, drifting view, so the crop, the antialias step and the zero padding all matter
STRONG = dict(rotation_deg=20.0, zoom_out=1.3, zoom_out_p=0.5, hflip_p=0.5, time_varying=True)


@pytest.fixture(scope="module")
def video():
    return generate_video(target_domain_config(120, 160, 6, motion_blur=False), [3, 1])


def psnr(a, b) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


def _params(video, seed, **kw):
    pipe = ViewPipeline(AugmentConfig(out_size=OUT, **kw))
    return pipe, pipe.sample(np.random.default_rng(seed), video.shape[1:3], len(video))


@pytest.mark.parametrize("antialias", [False, True])
def test_device_warp_equals_numpy_warp(video, antialias):
    for seed in range(6):
        pipe, p = _params(video, seed, jpeg_p=0.0, antialias=antialias, **STRONG)
        ref = pipe.apply(video, p)  # numpy / cv2 data path
        crop, mats = view_crop(video, p)
        got = render_views([torch.from_numpy(crop)], [mats], [None], OUT, antialias)[0].numpy()
        full = warp_video_torch(torch.from_numpy(video), p.matrices, OUT, antialias=antialias).numpy()
        diff = np.abs(got.astype(int) - ref)
        if antialias:  # cv2 INTER_AREA vs torch's antialiased bilinear pre-resize
            assert diff.mean() < 1.0 and psnr(got, ref) > 40, (seed, diff.mean(), psnr(got, ref))
        else:  # the same bilinear samples: float rounding only
            assert diff.max() <= 1 and diff.mean() < 1e-3, (seed, diff.max(), diff.mean())
        # the crop changes what the warp reads, not what it draws (with antialias, the pre-resize
        # of the crop samples on a lattice shifted from the whole frame's)
        crop_diff = np.abs(got.astype(int) - full)
        assert (crop_diff.mean() < 0.5 and psnr(got, full) > 45) if antialias else crop_diff.max() <= 1, \
            (seed, crop_diff.mean(), crop_diff.max(), psnr(got, full))


def test_crop_box_covers_the_view_and_is_smaller(video):
    smaller = 0
    for seed in range(10):
        _, p = _params(video, seed, jpeg_p=0.0, crop_area=(0.2, 0.5))
        x0, y0, x1, y1 = crop_box(p)
        assert 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120
        # every view pixel centre maps inside the crop (or outside the frame, where the view is zero)
        ys, xs = np.mgrid[:OUT[0], :OUT[1]] + 0.5
        pts = np.stack([xs.ravel(), ys.ravel()], -1)
        for m in p.matrices:
            inv = np.linalg.inv(m)
            src = pts @ inv[:2, :2].T + inv[:2, 2]
            in_frame = (src >= 0).all(1) & (src[:, 0] <= 160) & (src[:, 1] <= 120)
            s = src[in_frame]
            assert (s[:, 0] >= x0).all() and (s[:, 0] <= x1).all() and (s[:, 1] >= y0).all() and (s[:, 1] <= y1).all()
        smaller += (x1 - x0) * (y1 - y0) < 160 * 120
    assert smaller >= 8


@pytest.mark.parametrize("quality", [20, 50, 90])
def test_torchvision_jpeg_close_to_cv2(video, quality):
    pipe, p = _params(video, 4, jpeg_p=0.0)
    clean = pipe.apply(video, p)
    ref = jpeg(clean, quality)
    crop, mats = view_crop(video, p)
    got = render_views([torch.from_numpy(crop)], [mats], [np.full(len(video), quality)], OUT)[0].numpy()
    assert psnr(got, ref) > 32, psnr(got, ref)  # two libjpeg encoders at one quality
    # and it is a real JPEG at that quality: as far from the clean view as cv2's is
    assert abs(psnr(got, clean) - psnr(ref, clean)) < 1.5
    assert psnr(got, clean) < 60


def test_deferred_labels_identical_to_data_path(video):
    pipe = ViewPipeline(AugmentConfig(out_size=OUT, **STRONG))
    a = prepare_real(video, OUT, pipe, np.random.default_rng(7))
    b = prepare_real_deferred(video, OUT, pipe, np.random.default_rng(7))
    np.testing.assert_array_equal(a["matrices"], b["matrices"])  # teacher -> student, bit for bit
    np.testing.assert_array_equal(a["teacher"], b["teacher"])
    np.testing.assert_array_equal(a["frame_valid"], b["frame_valid"])
    assert a["weight"] == b["weight"] == 1.0
    # the same generator draws, so the runs stay in step whichever path renders the view
    r1, r2 = np.random.default_rng(7), np.random.default_rng(7)
    prepare_real(video, OUT, pipe, r1), prepare_real_deferred(video, OUT, pipe, r2)
    assert r1.random() == r2.random()


def test_batch_maker_device_path_matches_cpu_path(caplog):
    d = DataConf(real=[], clip_len=6, num_queries=8)  # the built-in target-domain clips
    aug = AugmentConfig(jpeg_quality=(40, 90))
    cpu = BatchMaker(d, aug, OUT, n_real=2, n_syn=0, seed=3)
    dev = BatchMaker(d, dataclasses.replace(aug, device="cuda"), OUT, n_real=2, n_syn=0, seed=3)
    a, b = cpu.next_batch(), dev.next_batch()
    assert b.real.student_video is None and len(b.real.student_source.crops) == 2
    torch.testing.assert_close(a.real.matrices, b.real.matrices, rtol=0, atol=0)
    torch.testing.assert_close(a.real.teacher_video, b.real.teacher_video, rtol=0, atol=0)
    with caplog.at_level(logging.WARNING):
        r = render_student_views(b.to(torch.device("cpu")), "cuda" if torch.cuda.is_available() else "cpu")
        if not torch.cuda.is_available():
            r = render_student_views(b, "cuda")  # falls back to the CPU, says so once
            assert any("no CUDA device" in m for m in caplog.messages)
    assert r.real.student_source is None and r.real.student_video.shape == a.real.student_video.shape
    assert psnr(from_model_range(r.real.student_video), from_model_range(a.real.student_video)) > 30
    assert cpu.state_dict()["rng"] == dev.state_dict()["rng"]


def test_device_config_is_validated():
    with pytest.raises(ValueError, match="device"):
        AugmentConfig(device="gpu")
    with pytest.raises(ValueError, match="blur_p"):
        AugmentConfig(device="cuda", blur_p=0.5)
    AugmentConfig(device="cuda")


def test_cpu_batches_pass_through():
    b = Batch()
    assert render_student_views(b, "cuda") is b


@pytest.mark.gpu
def test_device_view_on_cuda_matches_cpu(video):
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    for seed in range(3):
        _, p = _params(video, seed, **STRONG)
        crop, mats = view_crop(video, p)
        c = torch.from_numpy(crop)
        cpu = render_views([c], [mats], [p.jpeg_quality], OUT)[0].numpy()
        gpu = render_views([c], [mats], [p.jpeg_quality], OUT, device="cuda")
        assert gpu.device.type == "cuda"
        assert psnr(gpu[0].cpu().numpy(), cpu) > 30  # nvjpeg vs libjpeg, float resize vs uint8 resize


def test_train_cli_with_device_views(tmp_path):
    """The real CLI on the tiny debug run: augment.device=cuda renders in the loop (here on the CPU)."""
    import math

    from train_runs import TINY_OVERRIDES, losses, run_cli

    run = tmp_path / "run"
    p = run_cli(["train", *TINY_OVERRIDES, "augment.device=cuda", f"hydra.run.dir={run}"], cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert losses(run) and all(math.isfinite(v) for v in losses(run))
    if not torch.cuda.is_available():
        assert (p.stdout + p.stderr).count("no CUDA device; student views are rendered in torch on the CPU") == 1
    bad = run_cli(["train", *TINY_OVERRIDES, "augment=strong", "augment.device=cuda",
                   f"hydra.run.dir={tmp_path / 'bad'}"], cwd=tmp_path)
    assert bad.returncode != 0 and "blur_p" in bad.stderr + bad.stdout
