#!/usr/bin/env python
"""More than one candidate per frame, chosen by a learned verifier: does it beat the single refined teacher?

Issue 29, item 3 (after Track-On-R's verifier, which picks among several teachers' candidates per frame). For
every label the trainer would use (teacher queries, visible, after the query frame) there are three candidates
on the clean full-resolution frames: the network's point, its refinement (`model.refine`, the shipped settings)
and Lucas-Kanade chained from the query point. The verifier (`model.refine.verifier`: an MLP over its
`FEATURES`, per candidate: the candidate's ZNCC with the query's template and its margin over the others', the
distances between the candidates, the refinement's chain score, the network's visibility, the frame's distance
from the query frame, the distance to the frame's edge) learns P(within 2 px of the truth) on logs whose truth is
known (camera paths over real frames, `scripts/make_ego_mcap.py`, another seed than the audited log). Per frame
the most probable candidate wins; as a keep rule, P(refined) is the label's confidence. Scored against the same
labels' truth on the audited log (px at 256², medians):

    python scripts/make_ego_mcap.py --videos DIR/cat.mp4 DIR/pillow.mp4 DIR/paragliding-launch.mp4 \\
        --nuisance all --cameras 8 --seed 777 --out outputs/camera/logs/verifier_train.mcap
    python scripts/verifier_audit.py --train outputs/camera/logs/verifier_train.mcap.truth.npz \\
        --audit outputs/camera/logs/ego_all.mcap.truth.npz --checkpoint bundled:ego-small --clips 16 \\
        --save model/weights/verifier.pt        # the shipped verifier (pseudo_label.verifier=bundled)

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

from refine_audit import compose  # noqa: E402  (the same recipe, experiment=finetune_ego augment=camera)


def collect(clips, model, cfg, seed: int) -> dict[str, np.ndarray]:
    """Per label (rows): the candidates' features [N, 3, F], their errors [N, 3] (px at 256²), the refinement's
    chain score and forward-backward distance [N] (px at 256²)."""
    import torch

    from augment import ViewPipeline
    from augment.affine import resize_matrix
    from bootstap.train.feed.batches import prepare_real
    from bootstap.train.pseudo_labels import _fb_distance, run_teacher, sample_queries
    from bootstap.train.run.audit import _hom
    from model.frames import to_model_range
    from model.refine import pad_views, refine_model_tracks, smooth
    from model.refine.choice import lk_tracks
    from model.refine.verifier import features

    pl, rc = cfg.pseudo_label, cfg.pseudo_label.refine
    size = tuple(model.image_size)
    pipe = ViewPipeline(dataclasses.replace(cfg.augment, out_size=size))
    rng = np.random.default_rng([seed, 31337])
    gen = torch.Generator().manual_seed(seed)
    rows: dict[str, list] = {k: [] for k in ("feat", "err", "score", "fb")}
    for clip in clips:
        item = prepare_real(clip.frames, size, pipe, rng, refine_side=rc.size)
        video = to_model_range(item["teacher"][None], "cpu")
        t = video.shape[1]
        q = sample_queries(1, t, cfg.data.num_queries, size, pl, gen, video)
        with torch.no_grad():
            tv = run_teacher(lambda v, qq: model(v, qq), video, q, pl, model.bin_size, model.num_bins[0])
            frames, hw = pad_views([item["refine"]])
            refined, score = refine_model_tracks(frames, hw, tv.tracks, q, size, rc)
            fb = _fb_distance(frames, hw, refined, q, tv.confident & tv.known & (score >= pl.frame_min_score), size,
                              rc)[0].numpy()
        hr, wr = (int(v) for v in hw[0])
        sxy = torch.tensor([wr / size[1], hr / size[0]])  # model px -> refine px, (x, y)
        to_bins = np.array([256.0 / wr, 256.0 / hr])  # refine px -> px at 256²
        q_ref = torch.cat([q[..., :1], q[..., 1:].flip(-1) * sxy], -1)
        raw, ref = tv.tracks.flip(-1) * sxy, refined.flip(-1) * sxy
        gray = smooth(frames.float(), rc.smooth)
        feat = features(gray, q_ref, raw, ref, score, tv.p_visible, hw, rc.template)[0].numpy()  # [T, Q, 3, F]
        lk = lk_tracks(gray[0].clamp(0, 255).round().to(torch.uint8).numpy(), q_ref[0].numpy())  # as `features`
        cands = np.stack([raw[0].numpy(), ref[0].numpy(), lk], 2)  # [T, Q, 3, 2]
        # the truth: logged px -> refine px (the full-frame resize), through each query
        r = resize_matrix(clip.truth.size, (hr, wr))
        qn = q_ref[0].numpy()
        tq = qn[:, 0].round().astype(int)
        q_log = np.einsum("ij,nj->ni", np.linalg.inv(r), _hom(qn[:, 1:]))[:, :2]
        gt = np.einsum("ij,ntj->nti", r, _hom(clip.truth.track(clip.topic, np.arange(t) + clip.start,
                                                                tq + clip.start, q_log)))
        gt = (gt[..., :2] / gt[..., 2:3]).transpose(1, 0, 2)  # [T, Q, 2]
        inside = np.isfinite(gt).all(-1) & (gt[..., 0] >= 0) & (gt[..., 0] < wr) & (gt[..., 1] >= 0) & (gt[..., 1] < hr)
        mask = inside & (np.arange(t)[:, None] > tq[None]) & tv.confident[0].numpy() & tv.known[0].numpy()
        rows["feat"].append(feat[mask])
        rows["err"].append(np.linalg.norm((cands - gt[:, :, None]) * to_bins, axis=-1)[mask])  # [N, 3]
        rows["score"].append(score[0].numpy()[mask])
        rows["fb"].append(fb[mask] * to_bins.mean())
    return {k: np.concatenate(v) for k, v in rows.items()}


def filter_row(err: np.ndarray, conf: np.ndarray, keep_rate: float) -> dict[str, float]:
    """Kept / dropped within 4 px and their ratio at a keep rate, and the confidence's rank correlation with the
    error."""
    from bootstap.train.run.audit import spearman

    kept = conf >= np.quantile(conf, 1 - keep_rate)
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
    p.add_argument("--save", type=Path, default=None, help="write the trained verifier here (Verifier.save)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    overlap = {Path(a).resolve() for a in args.train} & {Path(a).resolve() for a in args.audit}
    if overlap:
        p.error(f"--train and --audit share {sorted(map(str, overlap))}: score the verifier on logs it never saw")

    import torch

    from bootstap.train.run.audit import load_audit_clips
    from model.refine.verifier import Verifier
    from model.weights import load_model

    torch.manual_seed(0)
    model, _ = load_model(args.checkpoint)
    model.eval()
    cfg = compose(["pseudo_label.refine.kind=zncc", "pseudo_label.cycle_filter=false",
                   "pseudo_label.frame_min_score=0.7", "pseudo_label.track_min_score=0.7", f"trainer.seed={args.seed}"])
    tr = collect(load_audit_clips(args.train, cfg.data.clip_len, cfg.data.max_side, args.train_clips), model, cfg,
                 args.seed + 1)
    te = collect(load_audit_clips(args.audit, cfg.data.clip_len, cfg.data.max_side, args.clips), model, cfg, args.seed)
    verifier = Verifier.fit(torch.from_numpy(tr["feat"]), torch.from_numpy(tr["err"] < 2), args.seed)
    if args.save:
        verifier.save(args.save)
    prob = verifier(torch.from_numpy(te["feat"])).numpy()  # [N, 3]: network, refined, Lucas-Kanade
    err = te["err"]
    n = np.arange(len(err))
    # the shipped per-frame choice (refine.candidates=lk): Lucas-Kanade where its template score beats the chain's
    by_score = np.where(te["feat"][:, 2, 0] > te["score"], err[:, 2], err[:, 1])
    pick = prob.argmax(1)
    rows = {"network": err[:, 0], "refined": err[:, 1], "lucas-kanade": err[:, 2],
            "choice by match score (refined or LK)": by_score, "verifier choice (3 candidates)": err[n, pick],
            "best candidate per frame (oracle)": err.min(1)}
    out = {"train_labels": len(tr["err"]), "audit_labels": len(err), "choice": {}, "filter": {},
           "picked": {"refined": float((pick == 1).mean()), "lucas-kanade": float((pick == 2).mean()),
                      "network": float((pick == 0).mean())}}
    print(f"verifier: {len(tr['err'])} labels from {args.train_clips} clips; audit: {len(err)} labels from "
          f"{args.clips} clips of {', '.join(args.audit)}; the verifier picks refined / LK / network "
          + " / ".join(f"{100 * v:.0f} %" for v in out["picked"].values()) + "\n")
    print("| labels | median px | within 1 px | within 4 px |\n|---|---|---|---|")
    for name, e in rows.items():
        out["choice"][name] = {"median_px": float(np.median(e)), "within1": float((e < 1).mean()),
                               "within4": float((e < 4).mean())}
        print(f"| {name} | {np.median(e):.3f} | {100 * (e < 1).mean():.1f} % | {100 * (e < 4).mean():.1f} % |")
    keep = float((te["score"] >= cfg.pseudo_label.frame_min_score).mean())
    confs = {"match score (the runs' filter)": (err[:, 1], te["score"]),
             "match score − FB / 4 (fb_max=4)": (err[:, 1], te["score"] - te["fb"] / 4),
             "verifier P(refined)": (err[:, 1], prob[:, 1]),
             "verifier choice, its P": (err[n, pick], prob[n, pick])}
    print(f"\nAs a keep rule, each at the match score filter's keep rate ({100 * keep:.0f} % at ≥ "
          f"{cfg.pseudo_label.frame_min_score}):\n")
    print("| confidence | kept within 4 | dropped within 4 | kept / dropped | rank corr. with error |\n|---|---|---|---|---|")
    for name, (e, c) in confs.items():
        r = filter_row(e, c, keep)
        out["filter"][name] = r
        print(f"| {name} | {100 * r['kept_within4']:.1f} % | {100 * r['dropped_within4']:.1f} % | {r['ratio']:.2f}× | "
              f"{r['spearman']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
