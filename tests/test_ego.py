"""Ego-motion pretraining pieces: the tilted generator camera, the real-texture training source, the
`pretrain_ego` preset and the baselines logged beside the training evaluation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from bootstap.data.labeled.real_texture_source import RealTextureSource, realtex_config
from bootstap.data.labeled.synth_scene import project_points, render
from bootstap.data.labeled.synthetic import SyntheticConfig, build_scene, generate_clip
from media_files import write_mp4
from test_synthetic import centroid, dot_texture


def test_tilted_camera_dot_lands_on_track():
    """camera_tilt renders the background with its full homography, and the tracks follow it exactly."""
    cfg = SyntheticConfig(height=96, width=128, length=12, num_layers=0, motion_scale=1.5, camera_tilt=0.15)
    checked = 0
    for seed in range(3):
        scene = build_scene(cfg, np.random.default_rng(seed))
        assert np.abs(scene.background.matrices(np.arange(12.0))[:, 2, :2]).max() > 1e-5  # really projective
        bh, bw = scene.background.texture.shape[:2]
        p = np.array([bw / 2 + 2.3, bh / 2 - 1.7])
        scene.background.texture = dot_texture(bh, bw, *p)
        frames = render(scene, np.arange(12.0), perspective_background=True)
        tr, occ = project_points(scene, np.array([-1]), p[None], np.arange(12.0))
        for k in range(12):
            x, y = tr[0, k]
            if occ[0, k] or not (5 < x < cfg.width - 5 and 5 < y < cfg.height - 5):
                continue
            assert np.hypot(*(centroid(frames[k]) - tr[0, k])) < 0.25
            checked += 1
    assert checked > 15


def test_no_tilt_keeps_the_affine_camera():
    scene = build_scene(SyntheticConfig(height=64, width=64, num_layers=0), np.random.default_rng(0))
    assert np.abs(scene.background.matrices(np.arange(24.0))[:, 2, :2]).max() == 0


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("tex")
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        base = (rng.random((72, 96, 3)) * 255).astype(np.uint8)
        write_mp4(d / f"{name}.mp4", [np.roll(base, i, axis=1) for i in range(10)], fps=10)
    return [str(d / "a.mp4"), str(d / "b.mp4")]


def test_realtex_source_is_camera_only_exact_and_resumable(videos):
    cfg = realtex_config((48, 48), 6, 16, {"motion_scale": 2.0})
    assert cfg.num_layers == 0 and cfg.size == (48, 48)
    src = RealTextureSource(videos, cfg, seed=3, frames_per_video=4)
    it = iter(src)
    first = [next(it) for _ in range(3)]
    state = src.state_dict()
    nxt = next(it)
    again = RealTextureSource(videos, cfg, seed=3, frames_per_video=4)
    again.load_state_dict(state)
    resumed = next(iter(again))
    np.testing.assert_array_equal(resumed.video, nxt.video)
    np.testing.assert_array_equal(resumed.tracks, nxt.tracks)
    for clip in first:
        assert clip.video.shape == (6, 48, 48, 3) and clip.tracks.shape[1:] == (6, 2)
        assert 0 < len(clip.tracks) <= 16
        q = clip.query_points.astype(int)
        assert not clip.occluded[np.arange(len(q)), q[:, 0]].any()  # 'first' queries: visible at the query
    assert len({c.source for c in first}) == 3
    # two readers draw disjoint clips
    r0 = RealTextureSource(videos, cfg, seed=3, rank=0, world_size=2, frames_per_video=4)
    r1 = RealTextureSource(videos, cfg, seed=3, rank=1, world_size=2, frames_per_video=4)
    s0 = {c.source for c in itertools.islice(r0, 3)}
    s1 = {c.source for c in itertools.islice(r1, 3)}
    assert len(s0) == len(s1) == 3 and not s0 & s1


def test_realtex_rejects_generator_only_keys():
    with pytest.raises(ValueError, match="data.generator: textures not a real-texture setting"):
        realtex_config((48, 48), 6, 16, {"textures": ["noise"]})


def test_batchmaker_draws_realtex_with_curriculum(videos):
    from augment import AugmentConfig
    from bootstap.train.feed.batches import BatchMaker
    from bootstap.train.train_config import DataConf

    d = DataConf(synthetic="realtex", texture_videos=videos, num_queries=8, clip_len=8,
                 curriculum=[{"until": 2, "length": 2, "motion_scale": 3.0}, {"until": 10, "length": 4}])
    maker = BatchMaker(d, AugmentConfig(), (32, 32), n_real=0, n_syn=2, seed=0)
    maker.set_step(0)
    assert maker.syn.cfg.length == 2 and maker.syn.cfg.motion_scale == 3.0
    maker.set_step(5)
    assert maker.syn.cfg.length == 4 and maker.syn.cfg.motion_scale == 1.0
    assert maker.syn.cfg.num_layers == 0


def test_static_baseline_scores_a_still_scene_perfectly():
    """An independent answer: on clips with no motion the static tracker is exact (AJ = delta = 1)."""
    from bootstap.evaluation.hook import EvalSets, baseline_scalars, with_benchmark_queries

    cfg = SyntheticConfig(height=32, width=32, length=4, num_layers=0, num_points=16, motion_scale=0.0)
    clips = [with_benchmark_queries(generate_clip(cfg, i)) for i in range(2)]
    out = baseline_scalars(EvalSets(labeled=clips), ["static"])
    assert out["eval/labeled/static/average_jaccard"] == pytest.approx(1.0)
    assert out["eval/labeled/static/average_pts_within_thresh"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="eval.baselines: unknown sift"):
        baseline_scalars(EvalSets(labeled=clips), ["sift"])


def test_pretrain_ego_preset_composes_and_validates():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bootstap.train.train_config import TrainConf, register, validate
    from conftest import REPO

    register()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose("pretrain", overrides=["experiment=pretrain_ego"])
    conf = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConf), cfg))
    validate(conf)
    assert [s["length"] for s in conf.data.curriculum] == [2, 4, 8, 16, 24]
    assert conf.data.generator["num_layers"] == 0 and conf.eval.baselines == ["static", "lk"]


def test_realtex_stops_with_one_line_when_no_clip_can_be_made(videos, monkeypatch):
    import bootstap.data.labeled.real_texture_source as rts
    from bootstap.data.core.types import NoUsableData

    def flat(*a, **k):
        raise ValueError("no trackable point: the pool frames are too flat (lower min_texture)")

    monkeypatch.setattr(rts, "make_real_texture_clip", flat)
    src = RealTextureSource(videos, realtex_config((48, 48), 4, 8, {}), frames_per_video=2)
    with pytest.raises(NoUsableData, match="50 clips in a row could not be made .*too flat"):
        next(iter(src))
    assert src.skips.total == 50
