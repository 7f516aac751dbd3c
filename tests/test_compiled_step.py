"""trainer.compile and trainer.precision (issue 25): the choice `auto` makes, the one-line eager fallback,
compiled == eager in fp32 (losses and gradients), resume exact within each mode."""

from __future__ import annotations

import logging

import pytest
import torch
from train_runs import TINY_OVERRIDES, losses, run_cli

from bootstap.train.feed.batch_types import Batch, RealBatch, SynBatch
from bootstap.train.run.build import CPU_COMPILE_MIN_STEPS, build_optimizer, compile_decision
from bootstap.train.state import TrainState
from bootstap.train.step import StepConfig, train_step
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import OptimConf, TrainConf
from model import TAPNext
from model.ops import compiling

CPU, CUDA = torch.device("cpu"), torch.device("cuda")


def _conf(**trainer) -> TrainConf:
    cfg = TrainConf()
    for k, v in trainer.items():
        setattr(cfg.trainer, k, v)
    return cfg


@pytest.mark.parametrize("setting, steps, device, fsdp, expected", [
    ("auto", 30, CPU, False, False),
    ("auto", CPU_COMPILE_MIN_STEPS, CPU, False, True),
    ("auto", 30, CUDA, False, True),
    ("auto", 30, CUDA, True, False),
    (True, 30, CPU, False, True),  # a YAML / CLI `true`
    ("True", 30, CPU, False, True),  # the same through the str field
    ("false", 10_000, CUDA, False, False),
])
def test_compile_auto_compiles_where_it_pays(setting, steps, device, fsdp, expected):
    cfg = _conf(compile=setting, steps=steps)
    cfg.dist.fsdp = fsdp
    use, why = compile_decision(cfg, device)
    assert use is expected and why


def test_compile_falls_back_to_eager_in_one_line_without_a_compiler(monkeypatch, caplog):
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr(compiling.shutil, "which", lambda name: None)
    m = torch.nn.Linear(2, 2)
    with caplog.at_level(logging.WARNING, logger="model.ops.compiling"):
        assert compiling.compile_module(m, CPU, "student") is m
        assert compiling.compile_in_place(m, CPU, "teacher") is False
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["trainer.compile: no C++ compiler on PATH (inductor needs g++ or clang++; set CXX); the student runs eager",
                     "trainer.compile: no C++ compiler on PATH (inductor needs g++ or clang++; set CXX); the teacher runs eager"]


def test_a_checkpoint_of_a_compiled_student_resumes_eager_and_back():
    """The saved student keys are the model's own, compiled or not: a run of 100,000 steps (compiled under
    auto) resumed with fewer steps (eager) failed on `_orig_mod.`-prefixed keys (scripts/gpu_pretrain.sh's
    time-budget resume). Checkpoints written with the prefix before the fix still load."""
    from bootstap.train.state import ModuleState

    tiny = dict(image_size=(32, 32), width=32, depth=1, num_heads=2, lru_width=32)
    torch.manual_seed(0)
    eager = TAPNext(**tiny)
    compiled = torch.compile(TAPNext(**tiny))  # wrapping compiles nothing until it is called
    saved = ModuleState(compiled).state_dict()
    assert set(saved) == set(eager.state_dict())
    ModuleState(eager).load_state_dict(saved)
    ModuleState(compiled).load_state_dict(ModuleState(eager).state_dict())
    legacy = {f"_orig_mod.{k}": v for k, v in eager.state_dict().items()}
    ModuleState(eager).load_state_dict(legacy)
    assert all(torch.equal(a, b) for a, b in zip(eager.state_dict().values(), compiled.state_dict().values()))


def _batch(step: int) -> Batch:
    g = torch.Generator().manual_seed(step)
    b, t, q = 2, 6, 5
    video = torch.rand(b, t, 32, 32, 3, generator=g) * 2 - 1
    qp = torch.cat([torch.zeros(b, q, 1), torch.rand(b, q, 2, generator=g) * 32], -1)
    tracks = qp[:, None, :, 1:] + torch.randn(b, t, q, 2, generator=g).cumsum(1)
    syn = SynBatch(video=video, query_points=qp, tracks_yx=tracks, visible=torch.rand(b, t, q, generator=g) > 0.2,
                   weight=torch.ones(b, q))
    shift = torch.eye(3).repeat(b, t, 1, 1)
    shift[..., 0, 2] = torch.linspace(0, 2, t)  # the student's view moves right by up to 2 px
    real = RealBatch(teacher_video=video.flip(0), student_video=video.flip(0).roll(1, dims=3), matrices=shift,
                     weight=torch.ones(b), frame_valid=torch.ones(b, t, dtype=torch.bool))
    return Batch(real=real, syn=syn)


def _state(compiled: bool):
    torch.manual_seed(0)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2)
    teacher = EmaTeacher(model)
    student = model
    if compiled:
        student = compiling.compile_module(model, CPU, "student")
        assert compiling.compile_in_place(teacher.module, CPU, "teacher")
    opt = build_optimizer(model, 1e-3, 0.01)
    cfg = StepConfig(total_steps=20, optim=OptimConf(lr=1e-3, warmup_steps=2), num_queries=5)
    return TrainState(student, teacher, opt, torch.Generator().manual_seed(0)), cfg


@pytest.mark.slow
def test_compiled_steps_equal_eager_steps_in_fp32():
    """20 steps of the whole step (teacher pseudo-labels, student on both streams, AdamW, EMA), compiled
    against eager: per-step losses within 1e-4 relative, and every step's gradients (taken just before AdamW
    applies them) within 1e-4 relative in norm, tensor by tensor."""
    runs = {}
    for compiled in (False, True):
        state, cfg = _state(compiled)
        names = [n for n, _ in state.teacher.module.named_parameters()]
        grads: list[dict[str, torch.Tensor]] = []

        def take(opt, args, kwargs):
            params = [p for g in opt.param_groups for p in g["params"]]
            by_id = {id(p): p for p in params}
            named = dict(zip(names, compiling_params(state)))
            grads.append({n: by_id[id(p)].grad.clone() for n, p in named.items() if p.grad is not None})

        state.optimizer.register_step_pre_hook(take)
        metrics = [train_step(state, [_batch(step)], cfg) for step in range(20)]
        runs[compiled] = metrics, grads
    (eager, eager_grads), (comp, comp_grads) = runs[False], runs[True]
    assert len(eager_grads) == len(comp_grads) == 20
    for e, c in zip(eager, comp):
        for key in ("loss", "syn/loss", "real/loss", "grad_norm"):
            assert c[key] == pytest.approx(e[key], rel=1e-4), (key, e[key], c[key])
    for step, (ge, gc) in enumerate(zip(eager_grads, comp_grads)):
        assert ge.keys() == gc.keys() and len(ge) > 20
        for k in ge:
            rel = float((gc[k] - ge[k]).norm() / ge[k].norm().clamp_min(1e-12))
            assert rel <= 1e-4, (step, k, rel)


def compiling_params(state: TrainState) -> list[torch.nn.Parameter]:
    """The student's parameters in the teacher's naming order (through the compile wrapper)."""
    from bootstap.runtime.sharding import unwrap

    return list(unwrap(state.student).parameters())


def _resume_equals_uninterrupted(tmp_path, extra):
    common = [*TINY_OVERRIDES, "trainer.steps=4", "trainer.checkpoint_every=100", "data.real_ratio=0.5", *extra]
    full, split = tmp_path / "full", tmp_path / "split"
    res = run_cli(["train", *common, f"hydra.run.dir={full}"], tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert run_cli(["train", *common, "trainer.stop_after=2", f"hydra.run.dir={split}"], tmp_path,
                   timeout=900).returncode == 0
    res = run_cli(["train", *common, f"hydra.run.dir={split}"], tmp_path, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "resumed from" in res.stdout + res.stderr
    assert len(losses(full)) == 4 and losses(split) == losses(full)  # identical floats
    return res.stdout + res.stderr


@pytest.mark.slow  # three CLI runs, ~80 s on the shared machine
def test_bf16_resume_equals_uninterrupted(tmp_path):
    _resume_equals_uninterrupted(tmp_path, ["trainer.precision=bf16"])
    fp32 = tmp_path / "fp32"
    res = run_cli(["train", *TINY_OVERRIDES, "trainer.steps=4", "trainer.checkpoint_every=100", "data.real_ratio=0.5",
                   "trainer.precision=fp32", f"hydra.run.dir={fp32}"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert losses(fp32) != losses(tmp_path / "full")  # bf16 really ran: its losses are not fp32's


@pytest.mark.slow
def test_compiled_resume_equals_uninterrupted(tmp_path):
    out = _resume_equals_uninterrupted(tmp_path, ["trainer.compile=true"])
    assert "trainer.compile: on (trainer.compile=true)" in out


@pytest.mark.parametrize("precision, device, width, native, expected", [
    ("auto", CUDA, 32, False, torch.bfloat16),
    ("auto", CPU, 128, True, torch.bfloat16),  # the bundled size on a CPU with AVX512-BF16 / AMX
    ("auto", CPU, 32, True, None),  # a width where bf16 is not measured to pay
    ("auto", CPU, 768, False, None),  # emulated bf16
    ("fp32", CUDA, 768, True, None),
    ("bf16", CPU, 32, False, torch.bfloat16),
])
def test_precision_auto_takes_bf16_where_it_pays(monkeypatch, precision, device, width, native, expected):
    from bootstap.train.run import build

    monkeypatch.setattr(build, "cpu_has_native_bf16", lambda: native)
    assert build.autocast_dtype(precision, device, width) is expected


@pytest.mark.slow
def test_clip_lengths_of_a_curriculum_compile_at_most_twice():
    """Three clip lengths (a curriculum's 4 -> 6 -> 8 frames) through one compiled model: the first length is
    compiled statically, the second once more with the length dynamic, the third reuses that graph."""
    import torch._dynamo

    torch._dynamo.reset()
    torch.manual_seed(0)
    m = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1).eval()
    compiled = compiling.compile_module(m, CPU, "model")
    q = torch.tensor([[[0.0, 10.0, 12.0], [1.0, 20.0, 5.0]]])
    before = compiling.compiled_graphs()
    with torch.no_grad():
        for t in (4, 6, 8, 6):
            video = torch.rand(1, t, 32, 32, 3) * 2 - 1
            assert torch.allclose(compiled(video, q)[0], m(video, q)[0], atol=1e-3)
    assert compiling.compiled_graphs() - before == 2
