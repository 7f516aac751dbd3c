"""`bootstap eval` / `bootstap eval-unlabeled` end to end on a tiny model, the trainer's hook, and the
augmentation pipeline as a label-free view."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest
import torch

from bootstap.cli import main as cli
from bootstap.evaluation.hook import EvalSets, run_eval, with_benchmark_queries
from augment import warp_points
from bootstap.evaluation.label_free import evaluate_unlabeled, pipeline_view_fn
from model import TAPNext
from model.checkpoint import export_checkpoint

FAST = ["data.num_frames=8", "data.num_points=24", "device=cpu"]


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
    return export_checkpoint(model, tmp_path_factory.mktemp("ckpt") / "tiny.pt")


@pytest.fixture(scope="module")
def tiny_mp4(tmp_path_factory) -> Path:
    """20 frames, 48x64, a smooth texture panning right by 2 px per frame (H.264 via PyAV)."""
    path = tmp_path_factory.mktemp("video") / "pan.mp4"
    rng = np.random.default_rng(0)
    big = (rng.random((48, 104, 3)) * 255).astype(np.uint8)
    big = np.clip(np.cumsum(np.cumsum(big.astype(np.float32) - 127.5, 0), 1) / 40 + 128, 0, 255).astype(np.uint8)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        for t in range(20):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(big[:, 2 * t:2 * t + 64]), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
    return path


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


# ----------------------------------------------------------------------------- bootstap eval
def test_eval_generator_end_to_end(tiny_ckpt, tmp_path, capsys):
    rc = cli(["eval", "data.path=generator", "data.num_videos=2", f"model.checkpoint={tiny_ckpt}",
              f"hydra.run.dir={tmp_path}", "eval.baselines=[static]", *FAST])
    out = capsys.readouterr().out
    assert rc == 0
    m = _metrics(tmp_path)
    for key in ("average_jaccard", "average_pts_within_thresh", "occlusion_accuracy", "jaccard_1", "jaccard_16",
                "pts_within_1", "pts_within_16"):
        assert 0.0 <= m[key] <= 1.0, key
    assert m["num_videos"] == 2 and len(m["per_video"]) == 2
    assert m["checkpoint"] == str(tiny_ckpt) and m["data"]["format"] == "generator"
    assert {"source", "average_jaccard", "num_queries"} <= set(m["per_video"][0])
    static = m["baselines"]["static"]
    assert 0.0 <= static["average_jaccard"] <= 1.0 and len(static["per_video"]) == 2
    preds = np.load(tmp_path / "predictions.npz")
    assert preds["tracks_0000"].shape[1:] == (8, 2) and len(preds["sources"]) == 2
    assert "tapnext" in out and "static" in out and "AJ" in out


def test_eval_tapvid_pickle_strided_with_support_points(tiny_ckpt, tmp_path):
    from bootstap.data.labeled.synthetic import SyntheticConfig, validation_set
    from bootstap.data.labeled.tapvid import write_tapvid_pickle

    clips = validation_set(SyntheticConfig(height=48, width=64, length=8, num_points=12), 2, seed=5)
    pkl = tmp_path / "tapvid_davis.pkl"
    write_tapvid_pickle(pkl, clips, layout="davis")
    run = tmp_path / "run"
    rc = cli(["eval", f"data.path={pkl}", f"model.checkpoint={tiny_ckpt}", f"hydra.run.dir={run}",
              "eval.query_mode=strided", "eval.support_grid=2", "eval.support_global=2", "eval.resolution=64",
              "eval.max_videos=1", "eval.save_predictions=false", "device=cpu"])
    assert rc == 0
    m = _metrics(run)
    assert m["data"]["format"] == "davis" and m["query_mode"] == "strided" and m["num_videos"] == 1
    assert 0.0 <= m["average_jaccard"] <= 1.0
    assert not (run / "predictions.npz").exists()


def test_eval_kubric_folder_is_detected(tiny_ckpt, tmp_path):
    import cv2

    from bootstap.data.labeled.synthetic import SyntheticConfig, validation_set

    root = tmp_path / "kubric_movif"
    for i, clip in enumerate(validation_set(SyntheticConfig(height=40, width=40, length=10, num_points=16), 2)):
        seq = root / f"seq{i}"
        (seq / "frames").mkdir(parents=True)
        for t, frame in enumerate(clip.video):
            cv2.imwrite(str(seq / "frames" / f"{t:03d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        np.save(seq / f"seq{i}.npy", {"coords": clip.tracks, "visibility": clip.occluded}, allow_pickle=True)
    run = tmp_path / "run"
    rc = cli(["eval", f"data.path={root}", f"model.checkpoint={tiny_ckpt}", f"hydra.run.dir={run}",
              "data.num_frames=8", "data.num_points=16", "eval.resolution=64", "device=cpu"])
    assert rc == 0
    m = _metrics(run)
    assert m["data"]["format"] == "kubric" and m["num_videos"] == 2 and 0 <= m["average_jaccard"] <= 1


def test_eval_rejects_misspelt_key_and_bad_type(tmp_path, capsys):
    rc = cli(["eval", "data.path=generator", "eval.quer_mode=first", f"hydra.run.dir={tmp_path}"])
    assert rc != 0 and "quer_mode" in capsys.readouterr().err
    rc = cli(["eval", "data.path=generator", "eval.support_grid=many", f"hydra.run.dir={tmp_path}"])
    assert rc != 0 and "support_grid" in capsys.readouterr().err
    rc = cli(["eval", "data.path=generator", "eval.query_mode=sideways", f"hydra.run.dir={tmp_path}"])
    assert rc != 0 and "sideways" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()


def test_eval_missing_data_path_is_one_line(tiny_ckpt, tmp_path, capsys):
    missing = tmp_path / "nope" / "tapvid_davis.pkl"
    rc = cli(["eval", f"data.path={missing}", f"model.checkpoint={tiny_ckpt}", f"hydra.run.dir={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and str(missing) in err and len(err.splitlines()) == 1
    rc = cli(["eval", f"model.checkpoint={tiny_ckpt}", f"hydra.run.dir={tmp_path}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "data.path" in err and len(err.splitlines()) == 1
    rc = cli(["eval", "data.path=generator", f"model.checkpoint={tmp_path / 'x.pt'}", f"hydra.run.dir={tmp_path}"])
    assert rc == 2 and "x.pt" in capsys.readouterr().err


# -------------------------------------------------------------------- bootstap eval-unlabeled
def _unlabeled(video: Path, ckpt: Path, run: Path, *extra: str) -> int:
    return cli(["eval-unlabeled", f"data.real=[{video}]", "data.clip_len=8", "data.max_clips=2",
                "eval.num_queries=16", f"model.checkpoint={ckpt}", f"hydra.run.dir={run}", "device=cpu", *extra])


def test_eval_unlabeled_is_deterministic(tiny_mp4, tiny_ckpt, tmp_path):
    assert _unlabeled(tiny_mp4, tiny_ckpt, tmp_path / "a", "eval.baselines=[static]") == 0
    assert _unlabeled(tiny_mp4, tiny_ckpt, tmp_path / "b", "eval.baselines=[static]") == 0
    a, b = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    assert a["summary"] == b["summary"] and a["per_clip"] == b["per_clip"]
    assert a["num_clips"] == 2 and a["summary"]["num_clips"] == 2
    s = a["summary"]
    for key in ("equivariance_px_median", "cycle_px_median", "jitter_px_median", "appearance_mean"):
        assert s[key] is None or s[key] >= 0.0, key
    assert a["baselines"]["static"]["summary"]["cycle_px_median"] == 0.0  # a static tracker comes back exactly
    assert _unlabeled(tiny_mp4, tiny_ckpt, tmp_path / "c", "eval.seed=1") == 0
    assert _metrics(tmp_path / "c")["summary"] != s


def test_eval_unlabeled_augment_view_and_errors(tiny_mp4, tiny_ckpt, tmp_path, capsys):
    rc = _unlabeled(tiny_mp4, tiny_ckpt, tmp_path / "aug", "view.kind=augment", "augment=strong",
                    "view.out_size=[32,48]")
    assert rc == 0
    assert "64x48)" in capsys.readouterr().out  # sizes are W×H, as `bootstap inspect` prints them
    m = _metrics(tmp_path / "aug")
    assert "PipelineView" in m["view"] and m["config"]["augment"]["time_varying"] is True
    rc = _unlabeled(tiny_mp4, tiny_ckpt, tmp_path / "x", "view.kindd=drift")
    assert rc != 0 and "kindd" in capsys.readouterr().err
    rc = _unlabeled(tmp_path / "missing.mp4", tiny_ckpt, tmp_path / "y")
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "missing.mp4" in err and len(err.splitlines()) == 1


def test_eval_unlabeled_on_shared_footage(shared_videos, tiny_ckpt, tmp_path):
    video = sorted(shared_videos.glob("*.mp4"))[0]
    assert _unlabeled(video, tiny_ckpt, tmp_path, "data.max_clips=1") == 0
    assert _metrics(tmp_path)["num_clips"] == 1


# ----------------------------------------------------------------------------- trainer hook
def test_run_eval_flat_keys_and_determinism(tiny_mp4, tmp_path):
    from bootstap.data.labeled.synthetic import SyntheticConfig, validation_set
    from bootstap.data.media.video_streams import read_video

    torch.manual_seed(1)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
    labeled = [with_benchmark_queries(c) for c in validation_set(SyntheticConfig(32, 32, length=8, num_points=16), 2)]
    frames, _ = read_video(tiny_mp4)
    sets = EvalSets(labeled=labeled, unlabeled=[frames[:8]])
    a = run_eval(model, sets, num_queries=16, seed=3)
    b = run_eval(model, sets, num_queries=16, seed=3)
    assert a == pytest.approx(b, nan_ok=True)
    for key in ("eval/labeled/average_jaccard", "eval/labeled/average_pts_within_thresh",
                "eval/labeled/occlusion_accuracy"):
        assert 0.0 <= a[key] <= 1.0
    for key in ("equivariance_median", "cycle_median", "jitter_median", "visibility_agreement", "appearance_mean"):
        assert f"eval/unlabeled/{key}" in a
    assert all(isinstance(v, float) for v in a.values())
    only = run_eval(model, EvalSets(labeled=labeled[:1]))
    assert set(only) == {k for k in a if k.startswith("eval/labeled/")}


# ------------------------------------------------------------- augmentation as a label-free view
def test_pipeline_view_matrices_match_the_rendered_view():
    """A blob at raster point c lands at M_t·c in view frame t (time-varying crop, rotation)."""
    from augment import AugmentConfig

    size, frames = 96, 5
    c = np.array([45.3, 50.8])  # (x, y) raster
    xs = np.arange(size) + 0.5
    blob = np.exp(-((xs[None, :] - c[0]) ** 2 + (xs[:, None] - c[1]) ** 2) / (2 * 2.5**2))
    video = np.repeat(np.repeat((blob * 250).round().astype(np.uint8)[None, :, :, None], 3, axis=-1), frames, 0)
    cfg = AugmentConfig(crop_area=(0.6, 0.9), rotation_deg=15.0, time_varying=True, path_drift=0.1, jpeg_p=0.0)
    view_fn = pipeline_view_fn(cfg)  # out_size: the clip's size
    view, mats, out_size = view_fn(video, np.random.default_rng(2))
    assert view.shape == video.shape and out_size == (size, size) and mats.shape == (frames, 3, 3)
    assert not np.allclose(mats[0], mats[-1])
    for t in range(frames):
        w = view[t, :, :, 0].astype(np.float64)
        centroid = np.array([(w * xs[None, :]).sum(), (w * xs[:, None]).sum()]) / w.sum()
        np.testing.assert_allclose(centroid, warp_points(c, mats[t]), atol=0.15)
    view2, mats2, size2 = pipeline_view_fn(cfg, out_size=(48, 64))(video, np.random.default_rng(2))
    assert view2.shape == (frames, 48, 64, 3) and size2 == (48, 64)


def test_pipeline_view_in_label_free_evaluation():
    """The static tracker: zero error under a constant crop, caught by a time-varying one."""
    from augment import AugmentConfig
    from bootstap.evaluation.baselines import static_predictor

    rng = np.random.default_rng(0)
    clip = (rng.random((8, 48, 48, 3)) * 255).astype(np.uint8)
    constant = evaluate_unlabeled([clip], static_predictor, num_queries=32,
                                  view_fn=pipeline_view_fn(AugmentConfig(jpeg_p=0.0)))["summary"]
    drifting = evaluate_unlabeled([clip], static_predictor, num_queries=32,
                                  view_fn=pipeline_view_fn(AugmentConfig(jpeg_p=0.0, time_varying=True,
                                                                         path_drift=0.3)))["summary"]
    assert constant["equivariance_px_mean"] < 1e-3
    assert drifting["equivariance_px_mean"] > 0.5
