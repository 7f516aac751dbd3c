"""The pseudo-label audit (bootstap/train/run/audit.py) and the nuisances of supervised clips (data.syn_nuisance)."""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np
import pytest
import torch

from conftest import REPO
from test_ego import videos  # noqa: F401  (the texture videos fixture)

from augment import AugmentConfig, DriftConfig, NuisanceConfig
from bootstap.data.labeled.real_texture import RealTextureConfig, build_real_scene, sample_tracks
from bootstap.train.run.audit import PseudoLabelAudit, Truth, load_audit_clips
from bootstap.train.pseudo_labels import PseudoLabelConfig


def _script(name):
    spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def log(videos, tmp_path_factory):
    out = tmp_path_factory.mktemp("log") / "ego.mcap"
    rc = _script("make_ego_mcap").main(["--videos", *videos, "--out", str(out), "--cameras", "2", "--frames", "12",
                                        "--size", "48", "64", "--nuisance", "all", "--quality", "95"])
    assert rc == 0
    return out


def test_truth_tracks_equal_the_scene_tracks(videos):
    """The sidecar's homographies give the generator's own exact tracks of its sampled points."""
    from bootstap.data.labeled.real_texture import load_frame_pool

    pool, groups = load_frame_pool(videos, frames_per_video=4, max_side=640)
    cfg = RealTextureConfig(size=(48, 64), length=10, num_layers=0, num_points=16, seed=3)
    scene = build_real_scene(pool, cfg, 1, groups=groups)
    _, _, tracks, occ = sample_tracks(scene, cfg, 1)
    truth = Truth("x.mcap", (48, 64), ["/cam"], [scene.background.matrices(np.arange(10, dtype=np.float64))])
    got = truth.track(0, np.arange(10), np.full(len(tracks), 4), tracks[:, 4])
    assert np.abs(got - tracks).max() < 1e-4  # the tracks are stored as float32


def test_sidecar_round_trip_and_bad_file(log, tmp_path):
    truth = Truth.load(Truth.path_for(log))
    assert truth.log == "ego.mcap" and truth.size == (48, 64) and len(truth.topics) == 2
    assert truth.homographies[0].shape == (12, 3, 3)
    copy = tmp_path / "t.truth.npz"
    truth.save(copy)
    again = Truth.load(copy)
    assert again.topics == truth.topics and all(np.array_equal(a, b) for a, b in zip(again.homographies, truth.homographies))
    assert [p.name for p in tmp_path.iterdir()] == ["t.truth.npz"]  # atomic: no temp file left
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match=r"data.audit: .*bad.npz: not a ground-truth sidecar"):
        Truth.load(tmp_path / "bad.npz")


class Oracle(torch.nn.Module):
    """A 'tracker' that answers with the exact tracks of its clip (from the sidecar), in model px (y, x)."""

    def __init__(self, clip, image_size):
        super().__init__()
        self.clip, self.image_size = clip, image_size
        self.w = torch.nn.Parameter(torch.zeros(()))
        self.bin_size, self.num_bins = (image_size[0] / 256, image_size[1] / 256), (256, 256)

    def forward(self, video, queries):
        from augment.affine import resize_matrix

        b, t = video.shape[:2]
        r = resize_matrix(self.clip.truth.size, self.image_size)
        q = queries[0].numpy().astype(np.float64)
        ts = q[:, 0].round().astype(int)
        xy_model = q[:, [2, 1]]
        xy_log = (np.linalg.inv(r) @ np.c_[xy_model, np.ones(len(q))].T).T[:, :2]
        frames = np.arange(t) + self.clip.start  # forward passes only (no cycle filter in the test)
        xy = self.clip.truth.track(self.clip.topic, frames, ts + self.clip.start, xy_log)
        xy = (r @ np.c_[xy.reshape(-1, 2), np.ones(xy.size // 2)].T).T[:, :2].reshape(xy.shape)
        yx = torch.from_numpy(xy[..., ::-1].copy()).float().permute(1, 0, 2)[None]
        logits = torch.zeros(b, t, q.shape[0], 512)
        vis = torch.full((b, t, q.shape[0], 1), 10.0)
        return yx, logits, vis, None


def test_an_exact_teacher_has_zero_label_error(log):
    """With a teacher that knows the truth, every kept label is exact: the coordinate chain (student query ->
    teacher px -> log px -> plane -> frame t -> the student's view) is right."""
    clips = load_audit_clips([str(Truth.path_for(log))], clip_len=8, max_side=None, num_clips=2)
    assert [c.topic for c in clips] == [0, 1] and clips[0].frames.shape == (8, 48, 64, 3)
    cfg = PseudoLabelConfig(use_certainty=False, cycle_filter=False)
    audit = PseudoLabelAudit(clips[:1], AugmentConfig(crop_area=(0.4, 0.9)), cfg, (32, 32), 16, seed=0)
    oracle = Oracle(clips[0], (32, 32))
    out = audit.run(oracle, oracle)
    assert out["audit/kept_frames"] > 20
    assert out["audit/kept_median_px"] < 1e-3 and out["audit/kept_within4"] == 1.0
    assert 0 < out["audit/keep_rate"] <= 1  # tracks that leave the crop have no candidate frame
    assert out["audit/static_median_px"] > 0.5  # the clip moves: holding still is not exact
    again = audit.run(oracle, oracle)
    assert again.keys() == out.keys()  # fixed clips, views and queries: the same numbers (NaN where nothing dropped)
    assert all(np.isnan(v) and np.isnan(again[k]) or v == again[k] for k, v in out.items())


def test_training_logs_the_audit(log, tmp_path):
    from train_runs import TINY_OVERRIDES, rows, run_cli

    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, f"data.real=[{log}]", f"data.audit=[{Truth.path_for(log)}]",
                   "data.audit_clips=2", "trainer.steps=2", "eval.every=2", f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    audit = [r for r in rows(run) if "audit/keep_rate" in r]
    assert len(audit) == 1 and audit[0]["step"] == 2
    assert {"audit/kept_median_px", "audit/dropped_within4", "audit/student_median_px"} <= audit[0].keys()


def test_supervised_clip_nuisances_change_pixels_only_and_resume(tmp_path):
    from bootstap.train.feed.batches import BatchMaker
    from bootstap.train.train_config import DataConf

    nuis = NuisanceConfig(noise_p=1.0, jpeg_p=1.0, drift=DriftConfig(exposure_p=1.0))
    plain_d = DataConf(real=[], num_queries=8, clip_len=6)
    d = dataclasses.replace(plain_d, syn_nuisance=nuis)
    plain = BatchMaker(plain_d, AugmentConfig(), (32, 32), n_real=0, n_syn=2, seed=0)
    noisy = BatchMaker(d, AugmentConfig(), (32, 32), n_real=0, n_syn=2, seed=0)
    a, b = plain.next_batch().syn, noisy.next_batch().syn
    assert torch.equal(a.tracks_yx, b.tracks_yx) and torch.equal(a.visible, b.visible)
    assert not torch.equal(a.video, b.video)
    state = noisy.state_dict()
    want = noisy.next_batch().syn.video
    again = BatchMaker(d, AugmentConfig(), (32, 32), n_real=0, n_syn=2, seed=0)
    again.load_state_dict(state)
    assert torch.equal(again.next_batch().syn.video, want)


def test_nuisance_sets_and_presets_compose():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bootstap.train.train_config import TrainConf, register, validate

    register()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose("pretrain", overrides=["experiment=pretrain_robust"])
        cam = compose("train", overrides=["augment=camera", "data.real=[]"])
        with pytest.raises(Exception, match="exposur_p"):
            compose("train", overrides=["augment=camera", "augment.drift.exposur_p=1"])
    conf = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConf), cfg))
    validate(conf)
    assert [s["length"] for s in conf.data.curriculum][-1] == 96 and conf.data.syn_nuisance.enabled
    assert conf.model.checkpoint == "bundled:ego-small"
    camc = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConf), cam))
    assert camc.augment.drift.enabled and isinstance(camc.augment.drift, DriftConfig)
