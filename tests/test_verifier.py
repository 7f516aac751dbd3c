"""The learned verifier of refined labels (model.refine.verifier; docs/results.md §5.11): its features against
what they are known to be, fitting and the file round trip, and the trainer's keep rule (pseudo_label.verifier)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from model.refine import RefineConfig, smooth
from model.refine.verifier import FEATURES, Verifier, features
from tests.test_refine import moving_clip


def _col(name: str) -> int:
    return FEATURES.index(name)


def test_features_say_where_the_candidates_are_and_how_they_match():
    frames, queries, truth = moving_clip(t=8, size=(96, 128), q=6, gain=False)  # (x, y) px, queries (t, x, y)
    gray = smooth(frames, 0.6)[None]
    raw = truth + torch.tensor([3.0, 4.0])  # the network 5 px off, the refinement exact
    vis = torch.full(truth.shape[:2], 0.9)
    score = torch.full(truth.shape[:2], 0.8)
    f = features(gray, queries[None], raw[None], truth[None], score[None], vis[None], torch.tensor([[96, 128]]), 21)[0]
    assert f.shape == (8, 6, 3, len(FEATURES))
    net, ref, lk = f[..., 0, :], f[..., 1, :], f[..., 2, :]
    later = slice(1, None)
    assert (ref[later, :, _col("zncc")] > 0.95).all()  # the exact point matches its template
    assert (net[later, :, _col("zncc")] < ref[later, :, _col("zncc")]).all()
    # the distances to the other two, in CANDIDATES order; Lucas-Kanade follows the translation from the query
    # point: next to the refined point, 5 px from the network's
    five = torch.full((8, 6), math.log1p(5.0))
    assert torch.allclose(ref[..., _col("log_dist_a")], five, atol=1e-4)  # refined -> network
    assert (ref[later, :, _col("log_dist_b")] < math.log1p(0.5)).all()  # refined -> LK
    assert torch.allclose(net[..., _col("log_dist_a")], five, atol=1e-4)  # network -> refined
    assert torch.allclose(net[later, :, _col("log_dist_b")], five[later], atol=0.1)  # network -> LK
    assert torch.allclose(lk[later, :, _col("log_dist_a")], five[later], atol=0.1)  # LK -> network
    assert torch.equal(ref[..., _col("chain_score")], score) and torch.equal(ref[..., _col("visible")], vis)
    t = torch.arange(8.0)[:, None] - queries[:, 0].round()[None]
    assert torch.allclose(ref[..., _col("age")], t / 8)
    x, y = truth[..., 0], truth[..., 1]
    edge = torch.minimum(torch.minimum(x, y), torch.minimum(128 - x, 96 - y)).clamp(-20, 20) / 20
    assert torch.allclose(ref[..., _col("edge")], edge, atol=1e-5)
    for c, name in enumerate(("is_network", "is_refined", "is_lk")):
        assert torch.equal(f[..., :, _col(name)], torch.eye(3)[c].expand(8, 6, 3))


def test_a_fitted_verifier_learns_a_rule_and_survives_its_file(tmp_path):
    gen = torch.Generator().manual_seed(0)
    feat = torch.rand(3000, 3, len(FEATURES), generator=gen)
    good = feat[..., _col("zncc")] > 0.6  # the rule: a good match is a good label
    v = Verifier.fit(feat, good, seed=0, steps=300)
    probe = torch.full((2, 3, len(FEATURES)), 0.5)
    probe[0, :, _col("zncc")], probe[1, :, _col("zncc")] = 0.95, 0.2
    p = v(probe)
    assert (p[0] > 0.9).all() and (p[1] < 0.1).all(), p
    acc = ((v(feat) > 0.5) == good).float().mean()
    assert acc > 0.97, acc
    v.save(tmp_path / "v.pt")
    again = Verifier.load(tmp_path / "v.pt")
    assert torch.equal(again(feat), v(feat))
    assert torch.equal(Verifier.fit(feat, good, seed=0, steps=300)(feat), v(feat))  # seeded: the same verifier


def test_a_file_that_is_not_a_verifier_is_named(tmp_path):
    bad = tmp_path / "model.pt"
    torch.save({"weights": torch.zeros(3)}, bad)
    with pytest.raises(ValueError, match=r"pseudo_label.verifier: .*model.pt: not a verifier"):
        Verifier.load(bad)
    v = Verifier.fit(torch.rand(50, 3, len(FEATURES)), torch.rand(50, 3) > 0.5, steps=5)
    v.save(tmp_path / "old.pt")
    d = torch.load(tmp_path / "old.pt", weights_only=True)
    d["features"] = d["features"][:-1]
    torch.save(d, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="its features .* are not this code's"):
        Verifier.load(tmp_path / "old.pt")
    with pytest.raises(ValueError, match="not a verifier"):
        Verifier.load(tmp_path / "missing.pt")


def test_the_shipped_verifier_drops_a_drifted_track_and_keeps_exact_ones():
    import bootstap.train.pseudo_labels as pl_mod
    from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels

    frames, _, truth = moving_clip(size=(128, 128), q=4, t=10, gain=False)
    shift = (truth - truth[:1])[:, :1].flip(-1)  # [T, 1, 2] (y, x) px: the texture's translation
    gray = torch.from_numpy(np.clip(frames.numpy(), 0, 255).astype(np.uint8))[None]

    def teacher(video, queries):  # exact tracks, confidently visible
        t, q = video.shape[1], queries.shape[1]
        return queries[:, None, :, 1:] + shift[None, :t], torch.zeros(1, t, q, 256), torch.full((1, t, q, 1), 10.0)

    real_refine = pl_mod.refine_model_tracks

    def sliding_refine(*args):  # the refinement with track 0 sliding 1.2 px a frame along x (onto a look-alike)
        out, score = real_refine(*args)
        out = out.clone()
        out[0, :, 0, 1] += 1.2 * torch.arange(out.shape[1], dtype=out.dtype)
        return out, score

    base = PseudoLabelConfig(use_certainty=False, cycle_filter=False, p_first=1.0, p_same_query=1.0, margin=2.0,
                             refine=RefineConfig(kind="zncc"))
    pl_mod.refine_model_tracks = sliding_refine
    try:
        res = {v: make_pseudo_labels(teacher, torch.zeros(1, 10, 128, 128, 3), torch.eye(3).expand(1, 10, 3, 3).clone(),
                                     (128, 128), 4, dataclasses.replace(base, verifier=v),
                                     torch.Generator().manual_seed(0), refine_frames=gray,
                                     refine_hw=torch.tensor([[128, 128]]))
               for v in ("", "bundled")}
    finally:
        pl_mod.refine_model_tracks = real_refine
    off, on = res[""].targets.coord_mask[0] > 0, res["bundled"].targets.coord_mask[0] > 0
    assert off[1:, 0].all()  # the score filter keeps the look-alike
    assert not on[5:, 0].any()  # 6 px and more off the truth: dropped
    assert on[1:, 1:].all()  # the exact tracks keep every frame
    p = res["bundled"].score[0]
    cut = base.verifier_min
    assert (p[1:, 1:] > cut).all() and (p[5:, 0] < cut).all()  # the label's confidence is P(within 2 px)
    assert 0 < res["bundled"].stats["verifier_p"] < 1


def test_verifier_settings_are_checked():
    from bootstap.train.pseudo_labels import PseudoLabelConfig

    with pytest.raises(ValueError, match=r"pseudo_label.verifier_min must lie in \[0, 1\]"):
        PseudoLabelConfig(refine=RefineConfig(kind="zncc"), verifier="bundled", verifier_min=1.5)
    with pytest.raises(ValueError, match="pseudo_label.verifier: /no/such/verifier.pt is not a file"):
        PseudoLabelConfig(refine=RefineConfig(kind="zncc"), verifier="/no/such/verifier.pt")
    with pytest.raises(ValueError, match="pseudo_label.verifier='bundled' judges refined labels: it needs "
                                         "pseudo_label.refine.kind=zncc"):
        PseudoLabelConfig(verifier="bundled")
