"""The step's math on CPU: teacher invariants, EMA, non-finite guard, pseudo-label targets, masks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from bootstap.train.feed.batch_types import Batch, SynBatch
from bootstap.train.run.build import build_optimizer
from bootstap.train.losses import LossWeights
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels, warp_yx
from bootstap.train.state import TrainState
from bootstap.train.step import NonFiniteError, StepConfig, train_step
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import OptimConf
from model import TAPNext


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
        total_steps=10, optim=OptimConf(lr=1e-3, warmup_steps=0), num_queries=5, max_nonfinite=max_nonfinite)


def test_step_config_carries_the_typed_sections_whole():
    from bootstap.train.train_config import LossConf, TrainConf

    cfg = TrainConf()
    cfg.loss.real_weight, cfg.optim.lr = 0.25, 3e-4
    scfg = StepConfig.from_conf(cfg)
    assert isinstance(scfg.loss, LossConf) and scfg.loss.real_weight == 0.25
    assert scfg.optim is cfg.optim and scfg.ema is cfg.ema and scfg.pseudo_label is cfg.pseudo_label
    assert scfg.lr_at(cfg.optim.warmup_steps) == pytest.approx(3e-4)


def test_state_dict_round_trip_restores_weights_optimizer_and_counters():
    state, cfg = _state(_tiny_model())
    train_step(state, [_syn_batch()], cfg)
    saved = {k: v for k, v in state.state_dict().items()}
    assert list(saved) == ["student", "teacher", "optimizer", "counters"]
    assert saved["counters"] == {"step": 1, "nonfinite_in_row": 0, "nonfinite_total": 0}
    import copy

    saved = copy.deepcopy(saved)
    fresh, _ = _state(_tiny_model(seed=7))
    fresh.load_state_dict(saved)
    assert fresh.step == 1
    a, b = train_step(state, [_syn_batch(seed=1)], cfg), train_step(fresh, [_syn_batch(seed=1)], cfg)
    assert a["loss"] == b["loss"] and a["grad_norm"] == b["grad_norm"]
    for p, q in zip(state.teacher.parameters(), fresh.teacher.parameters()):
        assert torch.equal(p, q)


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


def test_oracle_teacher_targets_equal_ground_truth_warped_by_the_view():
    """A "teacher" that returns the ground truth gives student targets = GT through the view."""
    from augment import AugmentConfig, ViewPipeline, inside_view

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
    inside = inside_view(gt_student.flip(-1), (size, size), margin=1.0)  # [1, W - 1): the one border rule
    after = torch.arange(t)[:, None] >= ts[None]
    weight = pl.track_weight[0] > 0
    assert torch.equal(pl.targets.visible[0][:, weight].bool(), (inside & after)[:, weight])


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


def test_coordinate_ce_on_one_view_equals_the_two_slices_exactly():
    """set_loss computes both axes' cross-entropy in one call on a view of the logits (no slice copies): the
    value and the gradient are those of the two per-axis calls, bit for bit."""
    import torch.nn.functional as F

    from bootstap.train.losses import LossWeights, set_loss, supervised_targets

    g = torch.Generator().manual_seed(0)
    b, t, q = 2, 5, 7
    tracks = torch.rand(b, t, q, 2, generator=g) * 64
    logits = torch.randn(b, t, q, 512, generator=g, requires_grad=True)
    vis = torch.randn(b, t, q, 1, generator=g)
    qp = torch.cat([torch.randint(0, t, (b, q, 1), generator=g).float(), torch.rand(b, q, 2, generator=g) * 64], -1)
    tgt = supervised_targets(qp, torch.rand(b, t, q, 2, generator=g) * 64, torch.rand(b, t, q, generator=g) < 0.8)
    ce = set_loss(tracks, logits, vis, tgt, (256, 256), (0.25, 0.25), LossWeights())["ce"]
    (grad,) = torch.autograd.grad(ce, [logits])
    labels = torch.round(torch.clamp(tgt.yx / 0.25 - 0.5, min=0.0).clamp(max=255.0)).long()
    two = F.cross_entropy(logits[..., :256].flatten(0, -2), labels[..., 0].flatten(), reduction="none") + \
        F.cross_entropy(logits[..., 256:].flatten(0, -2), labels[..., 1].flatten(), reduction="none")
    m = tgt.coord_mask
    ref = torch.where(m > 0, two.view_as(m) * m, 0.0).sum() / m.sum().clamp_min(1.0)
    (ref_grad,) = torch.autograd.grad(ref, [logits])
    assert torch.equal(ce, ref) and torch.equal(grad, ref_grad)
