#!/usr/bin/env python
"""More than one candidate per frame, chosen by a learned verifier: does it beat the single refined teacher?

Issue 29, item 3 (after Track-On-R's verifier, which picks among several teachers' candidates per frame). For
every label the trainer would use (teacher queries, visible, after the query frame) there are three candidates
on the clean full-resolution frames: the network's point, its refinement (`model.refine`, the shipped settings)
and Lucas-Kanade chained from the query point. A small MLP, trained on logs whose truth is known (camera paths
over real frames, `scripts/make_ego_mcap.py`, other seeds than the audited log), reads per candidate:

    its ZNCC with the query's template and its margin over the other candidates' scores, the refinement's own
    chain score, the distances between the candidates, the forward-backward distance of the refined track
    (`pseudo_label.fb_max`'s check), the network's visibility, the frame's distance from the query frame and
    the candidate's distance to the frame's edge

and predicts P(candidate within 2 px of the truth). Per frame the most probable candidate wins; its probability
is the label's confidence. Scored against the same labels' truth on the audited log (px at 256², medians):

    python scripts/make_ego_mcap.py --videos DIR/cat.mp4 DIR/pillow.mp4 DIR/paragliding-launch.mp4 \\
        --nuisance all --cameras 8 --seed 777 --out outputs/camera/logs/verifier_train.mcap
    python scripts/verifier_audit.py --train outputs/camera/logs/verifier_train.mcap.truth.npz \\
        --audit outputs/camera/logs/ego_all.mcap.truth.npz --checkpoint bundled:ego-small --clips 16

The labels are scored in the teacher's frame (the student's warp maps labels and truth alike), so the figures
sit beside §5.1's but are not the same frames.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

CANDIDATES = ("network", "refined", "lucas-kanade")
FB_FEATURE = 5  # the column of the forward-backward distance in `collect`'s features


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bootstap.train.train_config import register

    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        return OmegaConf.to_object(hydra_compose("train", ["experiment=finetune_ego", "augment=camera", *overrides]))


def collect(clips, model, cfg, seed: int) -> dict[str, np.ndarray]:
    """Per label (rows): the features of the three candidates [N, 3, F], their errors [N, 3] (px at 256²), the
    refinement's chain score and forward-backward distance [N], and the clip index [N]."""
    import torch

    from augment import ViewPipeline
    from augment.affine import resize_matrix
    from bootstap.train.feed.batches import prepare_real
    from bootstap.train.pseudo_labels import _fb_distance, run_teacher, sample_queries
    from bootstap.train.run.audit import _hom
    from model.frames import to_model_range
    from model.refine import pad_views, refine_model_tracks, smooth
    from model.refine.choice import lk_tracks, template_scores

    pl = cfg.pseudo_label
    rc = pl.refine
    size = tuple(model.image_size)
    pipe = ViewPipeline(dataclasses.replace(cfg.augment, out_size=size))
    rng = np.random.default_rng([seed, 31337])
    gen = torch.Generator().manual_seed(seed)
    rows: dict[str, list] = {k: [] for k in ("feat", "err", "score", "fb", "clip")}
    for ci, clip in enumerate(clips):
        item = prepare_real(clip.frames, size, pipe, rng, refine_side=rc.size)
        video = to_model_range(item["teacher"][None], "cpu")
        t = video.shape[1]
        q = sample_queries(1, t, cfg.data.num_queries, size, pl, gen, video)
        with torch.no_grad():
            vis = torch.sigmoid(model(video, q)[2].float())[0, ..., 0]  # [T, Q]
            tv = run_teacher(lambda v, qq: model(v, qq), video, q, pl, model.bin_size, model.num_bins[0])
            frames, hw = pad_views([item["refine"]])
            refined, score = refine_model_tracks(frames, hw, tv.tracks, q, size, rc)
            trusted = tv.confident & tv.known & (score >= pl.frame_min_score)
            fb = _fb_distance(frames, hw, refined, q, trusted, size, rc)[0]
        hr, wr = (int(v) for v in hw[0])
        sxy = np.array([wr / size[1], hr / size[0]])  # model px -> refine px, (x, y)
        to_bins = np.array([256.0 / wr, 256.0 / hr])  # refine px -> px at 256²
        raw = tv.tracks[0].numpy()[..., ::-1] * sxy  # (x, y) refine px [T, Q, 2]
        ref = refined[0].numpy()[..., ::-1] * sxy
        q_ref = np.concatenate([q[0, :, :1].numpy(), q[0, :, [2, 1]].numpy() * sxy], -1)
        gray = smooth(frames[0].float(), rc.smooth)
        lk = lk_tracks(gray.clamp(0, 255).round().to(torch.uint8).numpy(), q_ref)
        cands = np.stack([raw, ref, lk], 2)  # [T, Q, 3, 2]
        qt = torch.from_numpy(q_ref[None]).float()
        z = np.stack([template_scores(gray[None], torch.from_numpy(c[None]).float(), qt, rc.template)[0].numpy()
                      for c in (raw, ref, lk)], -1)  # [T, Q, 3]
        # the truth: logged px -> refine px (the full-frame resize), through each query
        r = resize_matrix(clip.truth.size, (hr, wr))
        tq = q_ref[:, 0].round().astype(int)
        q_log = np.einsum("ij,nj->ni", np.linalg.inv(r), _hom(q_ref[:, 1:]))[:, :2]
        gt = clip.truth.track(clip.topic, np.arange(t) + clip.start, tq + clip.start, q_log)  # [Q, T, 2]
        gt = np.einsum("ij,ntj->nti", r, _hom(gt))
        gt = (gt[..., :2] / gt[..., 2:3]).transpose(1, 0, 2)  # [T, Q, 2]
        inside = np.isfinite(gt).all(-1) & (gt[..., 0] >= 0) & (gt[..., 0] < wr) & (gt[..., 1] >= 0) & (gt[..., 1] < hr)
        mask = inside & (np.arange(t)[:, None] > tq[None]) & tv.confident[0].numpy() & tv.known[0].numpy()
        err = np.linalg.norm((cands - gt[:, :, None]) * to_bins, axis=-1)  # [T, Q, 3]
        d = np.linalg.norm((cands[:, :, :, None] - cands[:, :, None]) * to_bins, axis=-1)  # [T, Q, 3, 3]
        edge = np.minimum.reduce([cands[..., 0], cands[..., 1], wr - cands[..., 0], hr - cands[..., 1]])
        s, f, v = score[0].numpy(), fb.numpy(), vis.numpy()
        age = (np.arange(t)[:, None] - tq[None]) / t
        feats = []
        for c in range(3):
            others = [o for o in range(3) if o != c]
            feats.append(np.stack([
                z[..., c], z[..., c] - z[..., others].max(-1), np.log1p(d[:, :, c, others[0]]),
                np.log1p(d[:, :, c, others[1]]), s, np.log1p(f * to_bins.mean()), v, age,
                np.clip(edge[..., c], -20, 20) / 20, *np.eye(3)[c][:, None, None] * np.ones_like(s)], -1))
        feat = np.stack(feats, 2)  # [T, Q, 3, F]
        rows["feat"].append(feat[mask])
        rows["err"].append(err[mask])
        rows["score"].append(s[mask])
        rows["fb"].append(f[mask] * to_bins.mean())
        rows["clip"].append(np.full(mask.sum(), ci))
    return {k: np.concatenate(v) for k, v in rows.items()}


def fit(feat: np.ndarray, good: np.ndarray, seed: int, hidden: int = 32, steps: int = 600):
    """An MLP shared by the candidates: features [N, 3, F] -> logit of 'within 2 px' [N, 3]."""
    import torch

    torch.manual_seed(seed)
    x = torch.from_numpy(feat.reshape(-1, feat.shape[-1])).float()
    mu, sd = x.mean(0), x.std(0).clamp_min(1e-6)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], hidden), torch.nn.GELU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.GELU(), torch.nn.Linear(hidden, 1))
    y = torch.from_numpy(good.reshape(-1)).float()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2, weight_decay=1e-4)
    for _ in range(steps):
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net((x - mu) / sd)[:, 0], y)
        opt.zero_grad()
        loss.backward()
        opt.step()

    def predict(f: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            xx = torch.from_numpy(f.reshape(-1, f.shape[-1])).float()
            return torch.sigmoid(net((xx - mu) / sd)[:, 0]).numpy().reshape(f.shape[:-1])

    return predict, float(loss.detach())


def filter_row(err: np.ndarray, conf: np.ndarray, keep_rate: float | None = None, threshold: float | None = None):
    """Kept / dropped within 4 px and their ratio, and the confidence's rank correlation with the error."""
    from bootstap.train.run.audit import spearman

    cut = np.quantile(conf, 1 - keep_rate) if keep_rate is not None else threshold
    kept = conf >= cut
    k4 = float((err[kept] < 4).mean()) if kept.any() else float("nan")
    d4 = float((err[~kept] < 4).mean()) if (~kept).any() else float("nan")
    return {"keep": float(kept.mean()), "kept_within4": k4, "dropped_within4": d4,
            "ratio": k4 / d4 if d4 else float("inf"), "spearman": spearman(conf, err)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--train", nargs="+", required=True, help="ground-truth sidecars the verifier learns from")
    p.add_argument("--audit", nargs="+", required=True, help="ground-truth sidecars it is scored on")
    p.add_argument("--checkpoint", default="bundled:ego-small")
    p.add_argument("--train-clips", type=int, default=48)
    p.add_argument("--clips", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-fb", action="store_true", help="the verifier without the forward-backward distance (the "
                   "check doubles the refinement's time)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    overlap = {Path(a).resolve() for a in args.train} & {Path(a).resolve() for a in args.audit}
    if overlap:
        p.error(f"--train and --audit share {sorted(map(str, overlap))}: score the verifier on logs it never saw")

    import torch

    from bootstap.train.run.audit import load_audit_clips
    from model.weights import load_model

    torch.manual_seed(0)
    model, _ = load_model(args.checkpoint)
    model.eval()
    cfg = compose(["pseudo_label.refine.kind=zncc", "pseudo_label.cycle_filter=false",
                   "pseudo_label.frame_min_score=0.7", "pseudo_label.track_min_score=0.7", f"trainer.seed={args.seed}"])
    tr = collect(load_audit_clips(args.train, cfg.data.clip_len, cfg.data.max_side, args.train_clips), model, cfg,
                 args.seed + 1)
    te = collect(load_audit_clips(args.audit, cfg.data.clip_len, cfg.data.max_side, args.clips), model, cfg, args.seed)
    cols = [i for i in range(tr["feat"].shape[-1]) if not (args.no_fb and i == FB_FEATURE)]
    predict, loss = fit(tr["feat"][..., cols], tr["err"] < 2, args.seed)
    prob = predict(te["feat"][..., cols])  # [N, 3]
    err = te["err"]
    n = np.arange(len(err))
    # the shipped per-frame choice (refine.candidates=lk): Lucas-Kanade where its template score beats the chain's
    by_score = np.where(te["feat"][:, 2, 0] > te["score"], err[:, 2], err[:, 1])
    pick = prob.argmax(1)
    rows = {name: err[:, c] for c, name in enumerate(CANDIDATES)}
    rows |= {"choice by match score (refined or LK)": by_score, "verifier choice (3 candidates)": err[n, pick],
             "best candidate per frame (oracle)": err.min(1)}
    out = {"train_labels": len(tr["err"]), "audit_labels": len(err), "train_loss": loss, "choice": {}, "filter": {}}
    print(f"verifier{' without the FB distance' if args.no_fb else ''}: {len(tr['err'])} labels from "
          f"{args.train_clips} clips (BCE {loss:.3f}); audit: {len(err)} "
          f"labels from {args.clips} clips of {', '.join(args.audit)}\n")
    print("| labels | median px | within 1 px | within 4 px | picked refined / LK / network |")
    print("|---|---|---|---|---|")
    for name, e in rows.items():
        share = {"verifier choice (3 candidates)": [(pick == c).mean() for c in (1, 2, 0)]}.get(name)
        extra = " / ".join(f"{100 * s:.0f} %" for s in share) if share else ""
        out["choice"][name] = {"median_px": float(np.median(e)), "within1": float((e < 1).mean()),
                               "within4": float((e < 4).mean())}
        print(f"| {name} | {np.median(e):.3f} | {100 * (e < 1).mean():.1f} % | {100 * (e < 4).mean():.1f} % | "
              f"{extra} |")
    score_keep = float((te["score"] >= cfg.pseudo_label.frame_min_score).mean())
    confs = {"match score (the runs' filter)": (err[:, 1], te["score"]),
             "match score − FB / 4 (fb_max=4)": (err[:, 1], te["score"] - te["fb"] / 4),
             "verifier P(refined)": (err[:, 1], prob[:, 1]),
             "verifier choice, its P": (err[n, pick], prob[n, pick])}
    print(f"\nAs a keep rule, each at the match score filter's keep rate ({100 * score_keep:.0f} % at ≥ "
          f"{cfg.pseudo_label.frame_min_score}):\n")
    print("| confidence | kept within 4 | dropped within 4 | kept / dropped | rank corr. with error |")
    print("|---|---|---|---|---|")
    for name, (e, c) in confs.items():
        r = filter_row(e, c, keep_rate=score_keep)
        out["filter"][name] = r
        print(f"| {name} | {100 * r['kept_within4']:.1f} % | {100 * r['dropped_within4']:.1f} % | {r['ratio']:.2f}× | "
              f"{r['spearman']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
