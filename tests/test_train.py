"""The trainer: config composition, CLI smoke, exact resume, teacher invariants, guardrails."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from bootstap.train import checkpointing as ckpt
from bootstap.train.train_config import ConfigError, register, validate
from bootstap.train.losses import LossWeights
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels, warp_yx
from bootstap.train.step import Batch, NonFiniteError, StepConfig, SynBatch, TrainState, build_optimizer, train_step
from bootstap.train.teacher import EmaTeacher
from model import TAPNext

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
register()

TINY_OVERRIDES = ["experiment=debug", "eval=none"]


def composed(overrides=(), name="train"):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def typed(overrides=(), name="train"):
    return OmegaConf.to_object(composed(overrides, name))


def group_options():
    for group in sorted(p.name for p in CONF.iterdir() if p.is_dir() and p.name != "hydra"):
        for f in sorted((CONF / group).glob("*.yaml")):
            yield group, f.stem


# presets that take their data paths as arguments (no default paths outside the repository)
NEEDS = {("data", "real_videos"): ["data.real=[video.mp4]"], ("experiment", "finetune_real"): ["data.real=[video.mp4]"],
         ("model", "tapnext_b"): ["model.checkpoint=tapnext_ckpt.npz"]}


@pytest.mark.parametrize("group,option", list(group_options()))
def test_every_group_option_composes(group, option):
    cfg = typed([f"{group}={option}", *NEEDS.get((group, option), [])])
    assert cfg.mode == "finetune"


def test_pretrain_config_composes():
    cfg = typed(name="pretrain")
    assert cfg.mode == "pretrain" and cfg.data.real_ratio == 0.0


@pytest.mark.parametrize("override", ["optim.lrr=1e-3", "data.batchsize=4", "trainer.stepz=3"])
def test_misspelt_key_fails(override):
    with pytest.raises(ConfigCompositionException, match=override.split("=")[0].split(".")[-1]):
        composed([override])


def test_wrong_type_fails():
    with pytest.raises(ConfigCompositionException, match="lr"):
        composed(["optim.lr=fast"])


def test_cross_field_checks_say_what_to_change(tmp_path):
    cfg = typed(["data.batch_size=3"])
    with pytest.raises(ConfigError, match="data.batch_size=3 is not divisible by the world size 2"):
        validate(cfg, world_size=2)
    cfg = typed([f"data.real=[{tmp_path / 'nope.mp4'}]"])
    with pytest.raises(ConfigError, match="nope.mp4.*does not exist"):
        validate(cfg)
    cfg = typed(["data.num_queries=300", "+data.generator.num_points=64"])
    with pytest.raises(ConfigError, match="num_queries=300 exceeds the generator's num_points=64"):
        validate(cfg)
    with pytest.raises(ValueError, match="crop_area"):
        typed(["augment.crop_area=[0.9,0.2]"])


def _run_cli(args, cwd, timeout=300):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "bootstap.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


def _losses(run_dir: Path) -> list[float]:
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [r["loss"] for r in rows if "loss" in r]


def test_two_step_cpu_smoke_through_the_cli(tmp_path):
    run = tmp_path / "run"
    res = _run_cli(["train", *TINY_OVERRIDES, f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    for key in ("loss", "syn/loss", "real/loss", "lr", "momentum", "keep_rate", "clips_per_s", "data_time"):
        assert key in rows[0], key
    assert ckpt.latest(run / "checkpoints").name == "step-0000002"
    assert (run / "config.yaml").is_file()
    from model.checkpoint import load_checkpoint

    for name in ("teacher.pt", "teacher_ckpt.npz", "teacher_torch.pt"):
        assert load_checkpoint(run / "export" / name).config.width == 32


@pytest.mark.parametrize("prefetch", [0, 2])
def test_stop_and_resume_equals_uninterrupted(tmp_path, prefetch):
    """3 steps + resume == 6 uninterrupted steps (the prefetching thread changes nothing)."""
    common = [*TINY_OVERRIDES, "trainer.steps=6", "trainer.checkpoint_every=100", "data.real_ratio=0.5"]
    full, split = tmp_path / "full", tmp_path / "split"
    assert _run_cli(["train", *common, f"hydra.run.dir={full}"], tmp_path).returncode == 0
    common.append(f"data.prefetch={prefetch}")
    first = _run_cli(["train", *common, "trainer.stop_after=3", f"hydra.run.dir={split}"], tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert len(_losses(split)) == 3
    second = _run_cli(["train", *common, f"hydra.run.dir={split}"], tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resumed from" in second.stdout + second.stderr
    assert _losses(split) == _losses(full)  # identical floats, not approximately


def _tiny_model(seed=0):
    torch.manual_seed(seed)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)


def _syn_batch(b=2, t=4, q=5, seed=0, nan=False):
    g = torch.Generator().manual_seed(seed)
    video = torch.rand(b, t, 32, 32, 3, generator=g) * 2 - 1
    if nan:
        video[0, 0, 0, 0, 0] = float("nan")
    qp = torch.cat([torch.zeros(b, q, 1), torch.rand(b, q, 2, generator=g) * 32], -1)
    tracks = qp[:, None, :, 1:].expand(b, t, q, 2).clone()
    return Batch(syn=SynBatch(video=video, query_points=qp, tracks_yx=tracks, visible=torch.ones(b, t, q, dtype=torch.bool),
                              weight=torch.ones(b, q)))


def _state(model, max_nonfinite=5):
    teacher = EmaTeacher(model)
    opt = build_optimizer(model, 1e-3, 0.01)
    return TrainState(model, teacher, opt, torch.Generator().manual_seed(0)), StepConfig(
        total_steps=10, lr=1e-3, num_queries=5, max_nonfinite=max_nonfinite, loss=LossWeights())


def test_teacher_is_frozen_eval_and_outside_the_optimizer():
    model = _tiny_model()
    state, cfg = _state(model)
    teacher = state.teacher
    teacher.train()
    assert teacher.training is False and teacher.module.training is False
    train_step(state, [_syn_batch()], cfg)
    t_ids = {id(p) for p in teacher.parameters()}
    opt_ids = {id(p) for g in state.optimizer.param_groups for p in g["params"]}
    assert not t_ids & opt_ids
    assert all(p.grad is None and not p.requires_grad for p in teacher.parameters())
    assert teacher.module.training is False


def test_ema_momentum_one_keeps_zero_copies():
    student = _tiny_model(1)
    teacher = EmaTeacher(_tiny_model(2))
    before = [p.clone() for p in teacher.parameters()]
    teacher.update(student, 1.0)
    assert all(torch.equal(a, b) for a, b in zip(before, teacher.parameters()))
    teacher.update(student, 0.0)
    assert all(torch.equal(a, b) for a, b in zip(student.parameters(), teacher.parameters()))
    teacher = EmaTeacher(_tiny_model(2))
    teacher.update(student, 0.75)
    for t0, s, t in zip(before, student.parameters(), teacher.parameters()):
        assert torch.allclose(t, 0.75 * t0 + 0.25 * s, atol=1e-7)


def test_injected_nan_is_skipped_counted_and_stops_after_n():
    model = _tiny_model()
    state, cfg = _state(model, max_nonfinite=2)
    before = [p.clone() for p in model.parameters()]
    m = train_step(state, [_syn_batch(nan=True)], cfg)
    assert m["skipped"] == 1.0 and m["nonfinite_total"] == 1.0
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters()))
    m = train_step(state, [_syn_batch()], cfg)  # a good step resets the run of failures
    assert m["skipped"] == 0.0 and state.nonfinite_in_row == 0
    train_step(state, [_syn_batch(nan=True)], cfg)
    with pytest.raises(NonFiniteError, match="step 3: loss or gradient norm non-finite for 2 steps in a row"):
        train_step(state, [_syn_batch(nan=True)], cfg)


def test_crash_in_the_middle_of_a_save_keeps_the_previous(tmp_path, monkeypatch):
    root = tmp_path / "checkpoints"
    ckpt.save(root, 1, {"x": torch.ones(3)}, "a: 1\n", {"step": 1})
    real_save = torch.save

    def crashing_save(obj, f, *a, **k):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save(root, 2, {"x": torch.zeros(3)}, "a: 2\n", {"step": 2})
    monkeypatch.setattr(torch, "save", real_save)
    assert ckpt.latest(root).name == "step-0000001"
    assert torch.equal(ckpt.load(ckpt.latest(root))["x"], torch.ones(3))
    half = root / "step-0000003"
    half.mkdir()
    (half / "state.pt").write_bytes(b"junk")  # no marker: never selected
    assert ckpt.latest(root).name == "step-0000001"
    for step in (4, 5, 6):
        ckpt.save(root, step, {"x": torch.full((1,), step)}, "", {}, keep=2)
    assert [s for s, _ in ckpt.complete_checkpoints(root)] == [5, 6]


def test_oracle_teacher_targets_equal_ground_truth_warped_by_the_view():
    """A "teacher" that returns the ground truth gives student targets = GT through the view."""
    from augment import AugmentConfig, ViewPipeline

    b, t, q, size = 1, 6, 40, 64
    rng = np.random.default_rng(0)
    # ground truth: points drifting right; the oracle answers for whatever queries it gets
    velocity = torch.tensor([0.5, 1.5])  # (y, x) px per frame

    def oracle(video, queries):
        tq = queries[..., 0]
        frames = torch.arange(video.shape[1], dtype=torch.float32)[None, :, None]
        direction = 1.0 if torch.equal(video, video_fwd) else -1.0  # the reversed clip moves the other way
        yx = queries[:, None, :, 1:] + direction * (frames - tq[:, None, :])[..., None] * velocity
        logits = torch.zeros(*yx.shape[:3], 2 * size)
        vis = torch.full((*yx.shape[:3], 1), 10.0)
        return yx, logits, vis

    video_fwd = torch.rand(b, t, size, size, 3) * 2 - 1
    pipe = ViewPipeline(AugmentConfig(out_size=(size, size), jpeg_p=0.0))
    params = pipe.sample(rng, (size, size), t)
    matrices = torch.from_numpy(params.matrices_from((size, size))).float()[None]
    cfg = PseudoLabelConfig(use_certainty=False, cycle_filter=True, p_same_query=0.0)
    gen = torch.Generator().manual_seed(0)
    pl = make_pseudo_labels(oracle, video_fwd, matrices, (size, size), q, cfg, gen)
    # recompute the ground truth independently from the student queries' teacher origin
    inv = torch.linalg.inv(matrices[0])
    ts = pl.query_points[0, :, 0].long()
    qs = pl.query_points[0, :, 1:]
    x, y = qs[:, 1], qs[:, 0]
    m = inv[ts]
    tx = m[:, 0, 0] * x + m[:, 0, 1] * y + m[:, 0, 2]
    ty = m[:, 1, 0] * x + m[:, 1, 1] * y + m[:, 1, 2]
    frames = torch.arange(t, dtype=torch.float32)[:, None]
    gt_teacher = torch.stack([ty[None] + (frames - ts[None]) * velocity[0], tx[None] + (frames - ts[None]) * velocity[1]], -1)
    gt_student = warp_yx(gt_teacher[None], matrices)[0]
    mask = pl.targets.coord_mask[0] > 0
    assert mask.sum() > 20
    assert torch.allclose(pl.targets.yx[0][mask], gt_student[mask], atol=1e-3)
    assert pl.stats["cycle_reject_rate"] == 0.0  # the oracle passes its own cycle check
    assert pl.stats["keep_rate"] > 0.3  # the rest start outside the crop and have no candidate frame
    inside = (gt_student >= 1).all(-1) & (gt_student <= size - 1).all(-1)
    after = torch.arange(t)[:, None] >= ts[None]
    weight = pl.track_weight[0] > 0
    assert torch.equal(pl.targets.visible[0][:, weight].bool(), (inside & after)[:, weight])


def test_two_process_gloo_keeps_teachers_identical(tmp_path):
    run = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port=29533",
                          "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=3", "data.batch_size=4",
                          f"hydra.run.dir={run}"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    meta = json.loads((ckpt.latest(run / "checkpoints") / "meta.json").read_text())
    assert meta["world_size"] == 2 and len(set(meta["teacher_digests"])) == 1


def test_evaluation_hook_panels_and_best_checkpoint(tmp_path):
    run = tmp_path / "run"
    res = _run_cli(["train", *TINY_OVERRIDES, "eval.every=1", "eval.labeled=generator", "eval.num_videos=1",
                    "eval.best_metric=eval/labeled/average_jaccard", "logging.panel_every=2",
                    f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if "eval/labeled/average_jaccard" in r]
    assert [r["step"] for r in evals] == [1, 2]
    assert all(0.0 <= r["eval/labeled/average_jaccard"] <= 1.0 for r in evals)
    from model.checkpoint import read_metadata

    best = read_metadata(run / "checkpoints" / "best" / "teacher.pt")
    assert best["eval/labeled/average_jaccard"] == max(r["eval/labeled/average_jaccard"] for r in evals)
    assert (run / "panels" / "step-0000002.png").is_file()


def test_sigterm_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    import signal
    import time

    run = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=500",
                             "trainer.checkpoint_every=1000", f"hydra.run.dir={run}"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    metrics = run / "metrics.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (metrics.is_file() and metrics.read_text().count("\n") >= 2):
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out[-3000:]
    assert "SIGTERM received" in out
    steps = [json.loads(line)["step"] for line in metrics.read_text().splitlines()]
    assert ckpt.latest(run / "checkpoints").name == f"step-{steps[-1]:07d}"


def test_ranks_read_disjoint_real_clips_through_the_batch_maker(tmp_path):
    """Both ranks get the same data seed; the source splits by reader index (fewer files than readers)."""
    from augment import AugmentConfig
    from bootstap.train.batches import BatchMaker
    from bootstap.train.train_config import DataConf
    from bootstap.evaluation.viz import write_video

    frames = np.random.default_rng(0).integers(0, 255, (60, 32, 32, 3), dtype=np.uint8)
    write_video(tmp_path / "a.mp4", frames, fps=10)
    d = DataConf(real=[str(tmp_path / "a.mp4")], clip_len=4, num_queries=4, max_side=None)
    seen = []
    for rank in (0, 1):
        maker = BatchMaker(d, AugmentConfig(jpeg_p=0.0), (32, 32), n_real=1, n_syn=0, seed=d.seed, rank=rank, world=2)
        it = iter(maker.real)
        seen.append({(c.source, round(float(c.timestamps[0]), 3)) for c in (next(it) for _ in range(6))})
    assert seen[0] and seen[1] and not seen[0] & seen[1]


def test_masked_out_non_finite_values_do_not_poison_the_loss():
    from bootstap.train.losses import Targets, tracking_loss

    b, t, q = 1, 3, 2
    yx = torch.full((b, t, q, 2), 10.0)
    yx[0, 1, 0] = float("nan")  # a NaN target where the mask is 0
    tgt = Targets(yx, torch.ones(b, t, q), torch.ones(b, t, q), torch.ones(b, t, q))
    tgt.coord_mask[0, 1, 0] = 0
    out = (torch.full((b, t, q, 2), 10.5), torch.zeros(b, t, q, 512), torch.zeros(b, t, q, 1))
    terms = tracking_loss(out, tgt, (256, 256), (1.0, 1.0), LossWeights())
    assert torch.isfinite(terms["loss"])
    tgt.coord_mask[0, 1, 0] = 1  # supervised NaN: dropped from the mask, still finite
    assert torch.isfinite(tracking_loss(out, tgt, (256, 256), (1.0, 1.0), LossWeights())["loss"])


def test_padded_frames_are_never_supervised_nor_queried():
    b, t, q, size = 1, 6, 24, 32

    def still(video, queries):  # a confident teacher that says every point stays put
        yx = queries[:, None, :, 1:].expand(b, video.shape[1], q, 2)
        return yx, torch.zeros(b, video.shape[1], q, 2 * size), torch.full((b, video.shape[1], q, 1), 10.0)

    valid = torch.tensor([[True, True, True, True, False, False]])  # the last two frames are padding
    pl = make_pseudo_labels(still, torch.zeros(b, t, size, size, 3), torch.eye(3).expand(b, t, 3, 3), (size, size), q,
                            PseudoLabelConfig(use_certainty=False, cycle_filter=False, p_same_query=0.0),
                            torch.Generator().manual_seed(0), frame_valid=valid)
    assert pl.targets.coord_mask[0, 4:].sum() == 0 and pl.targets.vis_mask[0, 4:].sum() == 0
    assert pl.targets.coord_mask[0, :4].sum() > 0
    assert (pl.query_points[0, :, 0] < 4).all()


def _torchrun(args, cwd, port):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                           f"--master_port={port}", "-m", "bootstap.cli", "train", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_fsdp_two_ranks_resume_equals_uninterrupted_and_exports(tmp_path):
    from model.checkpoint import load_checkpoint

    common = [*TINY_OVERRIDES, "trainer.steps=4", "data.batch_size=4", "dist.fsdp=true",
              "trainer.checkpoint_every=100"]
    full, split = tmp_path / "full", tmp_path / "split"
    res = _torchrun([*common, f"hydra.run.dir={full}"], tmp_path, 29581)
    assert res.returncode == 0, res.stderr[-4000:]
    assert _torchrun([*common, "trainer.stop_after=2", f"hydra.run.dir={split}"], tmp_path, 29582).returncode == 0
    res = _torchrun([*common, f"hydra.run.dir={split}"], tmp_path, 29583)
    assert res.returncode == 0, res.stderr[-4000:]
    assert _losses(split) == _losses(full) and len(_losses(full)) == 4
    assert load_checkpoint(full / "export" / "teacher.pt").config.width == 32
