"""Short from-scratch pretraining probes: which ingredient moves a small TAPNext off "static"?

Each probe trains the 64x64 small architecture (width 128, depth 4) for a few hundred steps on
generated clips and reports, on a fixed validation set of 48 clips ('first' queries, visible
points after the query frame), the median end-point error and the share within 1 / 2 px, next
to the "static" answer (every point stays at its query position). Model pixels throughout.

Ingredients (off by default; docs/results.md has the measured table):
  --motion K        generator motion scale (x4 makes "static" a poor answer at 64x64)
  --T N             clip length
  --no-per-layer    final-layer loss only
  --broadcast       query features on every frame after the query (model.broadcast_query)
  --pos sincos      image pos-emb initialised as the query embedding of each patch centre
  --mimetic A       mimetic attention init (Trockman & Kolter 2023): W_q W_k^T ~ A (Z + I) per head
  --attn W          auxiliary loss, weight W: head 0 of every ViT block, point-token queries over
                    the frame's image tokens, cross-entropy against the ground-truth patch
                    (bilinear weights over the 4 nearest patch centres); training only
  --data realtex    real-texture clips (bootstap.data.labeled.real_texture) from cat/pillow/paragliding,
                    validation from the held-out backpack/apple
  --init PATH       start from a checkpoint instead of random weights

    python scripts/pretrain_probe.py --name base --motion 4 --steps 250
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.train.feed.batches import prepare_syn  # noqa: E402
from model.frames import to_model_range  # noqa: E402
from bootstap.data.labeled.synthetic import SyntheticConfig, generate_clip, validation_set  # noqa: E402
from bootstap.train.losses import LossWeights, supervised_targets, tracking_loss  # noqa: E402
from bootstap.train.run.build import build_optimizer  # noqa: E402
from model.tapnext import TAPNext  # noqa: E402

S = 64  # frame size


def mimetic_init(attn, alpha: float) -> None:
    """Per head, W_q^h (W_k^h)^T = the rank-d part of alpha * (Z + I), Z ~ N(0, 1/C)."""
    c = attn.in_proj_weight.shape[1]
    d = c // attn.num_heads
    with torch.no_grad():
        for head in range(attn.num_heads):
            u, s, vt = torch.linalg.svd(alpha * torch.randn(c, c) / math.sqrt(c) + alpha * torch.eye(c))
            sl = slice(head * d, (head + 1) * d)
            attn.in_proj_weight[sl] = (u[:, :d] * s[:d].sqrt()).T
            attn.in_proj_weight[c:][sl] = vt[:d] * s[:d].sqrt()[:, None]


def patch_targets(yx: torch.Tensor, grid: int, patch: int) -> torch.Tensor:
    """[..., 2] (y, x) px -> [..., grid*grid] bilinear weights on the patch centres."""
    p = yx / patch - 0.5
    p0 = torch.floor(p)
    f = p - p0
    p0 = p0.long()
    tgt = torch.zeros(*yx.shape[:-1], grid * grid)
    for dy in (0, 1):
        for dx in (0, 1):
            r, c = (p0[..., 0] + dy).clamp(0, grid - 1), (p0[..., 1] + dx).clamp(0, grid - 1)
            w = (f[..., 0] if dy else 1 - f[..., 0]) * (f[..., 1] if dx else 1 - f[..., 1])
            tgt.scatter_add_(-1, (r * grid + c)[..., None], w[..., None])
    return tgt


def attention_loss(model: TAPNext, feats: dict, yx: torch.Tensor, mask: torch.Tensor, heads: int) -> torch.Tensor:
    grid = S // model.patch_size[0]
    hw = grid * grid
    tgt = patch_targets(yx, grid, model.patch_size[0])
    total = 0
    for i, y in feats.items():  # y: ln_1 output of block i, [B, T, N, C]
        att = model.blocks[i].vit_block.self_attention
        c = y.shape[-1]
        d = c // att.num_heads
        q = F.linear(y[:, :, hw:], att.in_proj_weight[:heads * d], att.in_proj_bias[:heads * d])
        k = F.linear(y[:, :, :hw], att.in_proj_weight[c:c + heads * d], att.in_proj_bias[c:c + heads * d])
        q, k = (z.unflatten(-1, (heads, d)).transpose(2, 3) for z in (q, k))
        logits = q @ k.transpose(-1, -2) / math.sqrt(d)  # [B, T, heads, Q, HW]
        ce = -(tgt[:, :, None] * logits.log_softmax(-1)).sum(-1).mean(2)
        total = total + (ce * mask).sum() / mask.sum().clamp_min(1)
    return total / len(feats)


def clip_sources(a):
    """(train clip maker seed -> LabeledClip, validation clips)."""
    if a.data == "realtex":
        if a.videos is None:
            raise SystemExit("--data realtex needs --videos DIR (cat, pillow, paragliding-launch, backpack, apple .mp4)")
        videos = a.videos
        from bootstap.data.labeled.real_texture import RealTextureConfig, load_frame_pool, make_real_texture_clip

        tpool, tgroups = load_frame_pool([videos / n for n in ("cat.mp4", "pillow.mp4", "paragliding-launch.mp4")],
                                         24, max_side=256)
        vpool, vgroups = load_frame_pool([videos / n for n in ("backpack.mp4", "apple.mp4")], 12, max_side=256)
        rcfg = RealTextureConfig(size=(S, S), length=a.T, num_points=a.Q, motion_scale=a.motion, min_texture=3.0)
        val = [make_real_texture_clip(vpool, rcfg, 10_000 + i, vgroups) for i in range(48)]
        return (lambda seed: make_real_texture_clip(tpool, rcfg, seed, tgroups)), val
    cfg = SyntheticConfig(height=S, width=S, length=a.T, num_points=a.Q, motion_scale=a.motion, num_layers=a.layers)
    vcfg = SyntheticConfig(height=S, width=S, length=a.T, num_points=a.Q, motion_scale=a.motion, p_first=1.0,
                           num_layers=a.layers)
    return (lambda seed: generate_clip(cfg, seed)), validation_set(vcfg, 48, seed=123)


def to_batch(clips, q_per_clip: int):
    ps = [prepare_syn(c, (S, S), q_per_clip) for c in clips]
    stack = lambda k: torch.from_numpy(np.stack([x[k] for x in ps]))  # noqa: E731
    return (to_model_range(np.stack([x["video"] for x in ps])), stack("query_points"), stack("tracks_yx"),
            stack("visible"), stack("weight"))


@torch.no_grad()
def evaluate(model: TAPNext, val, q_per_clip: int) -> dict:
    model.eval()
    errs, static = [], []
    for i in range(0, len(val), 16):
        v, q, yx, vis, _ = to_batch(val[i:i + 16], q_per_clip)
        out = model(v, q)
        frames = torch.arange(v.shape[1])[None, :, None]
        msk = vis.bool() & (frames > q[..., 0].long()[:, None])
        errs.append((out[0] - yx).norm(dim=-1)[msk])
        static.append((q[:, None, :, 1:] - yx).norm(dim=-1)[msk])
    model.train()
    e, s = torch.cat(errs), torch.cat(static)
    return dict(epe=e.median().item(), d1=(e < 1).float().mean().item(), d2=(e < 2).float().mean().item(),
                s_epe=s.median().item(), s_d1=(s < 1).float().mean().item(), s_d2=(s < 2).float().mean().item())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--name", required=True)
    p.add_argument("--out", type=Path, default=REPO / "outputs" / "probes")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--T", type=int, default=4)
    p.add_argument("--motion", type=float, default=1.0)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--bs", type=int, default=8)
    p.add_argument("--Q", type=int, default=64)
    p.add_argument("--layers", type=int, default=4, help="generator sprites per clip")
    p.add_argument("--data", choices=("gen", "realtex"), default="gen")
    p.add_argument("--videos", type=Path, default=None, help="--data realtex: folder of the real videos")
    p.add_argument("--mimetic", type=float, default=0.0)
    p.add_argument("--pos", choices=("normal", "sincos"), default="normal")
    p.add_argument("--broadcast", action="store_true")
    p.add_argument("--no-per-layer", action="store_true")
    p.add_argument("--attn", type=float, default=0.0)
    p.add_argument("--attn-heads", type=int, default=1)
    p.add_argument("--init", type=Path, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=100)
    a = p.parse_args(argv)
    torch.manual_seed(a.seed)
    torch.set_num_threads(2)
    model = TAPNext((S, S), width=128, patch_size=(8, 8), num_heads=4, lru_width=256, depth=4,
                    broadcast_query=a.broadcast, pos_init=a.pos)
    if a.init:
        from model.checkpoint import load_checkpoint

        model.load_state_dict(load_checkpoint(a.init).state_dict())
    if a.mimetic:
        for blk in model.blocks:
            mimetic_init(blk.vit_block.self_attention, a.mimetic)
    opt = build_optimizer(model, a.lr, 0.01, betas=(0.9, 0.95))
    weights = LossWeights(per_layer=not a.no_per_layer)
    make_clip, val = clip_sources(a)
    feats: dict[int, torch.Tensor] = {}
    for i, blk in enumerate(model.blocks):
        blk.vit_block.ln_1.register_forward_hook(lambda mod, inp, out, i=i: feats.__setitem__(i, out))
    rng = np.random.default_rng(a.seed)
    log = []
    t0 = time.time()
    print(a.name, 0, evaluate(model, val, a.Q), flush=True)
    for step in range(1, a.steps + 1):
        for g in opt.param_groups:
            g["lr"] = a.lr * min(1, step / a.warmup)
        v, q, yx, vis, w = to_batch([make_clip(int(rng.integers(1 << 31))) for _ in range(a.bs)], a.Q)
        tgt = supervised_targets(q, yx, vis, w)
        out = model(v, q, return_intermediates=True)
        terms = tracking_loss(out, tgt, model.num_bins, model.bin_size, weights)
        loss = terms["loss"]
        if a.attn:
            aux = attention_loss(model, feats, yx, tgt.coord_mask, a.attn_heads)
            loss = loss + a.attn * aux
        opt.zero_grad(set_to_none=True)
        loss.backward()
        gn = torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if step % 25 == 0:
            print(a.name, step, f"loss {loss.item():.2f} ce {terms['ce'].item():.3f} grad_norm {gn:.2f} "
                  f"t {time.time() - t0:.0f}s", flush=True)
        if step % a.eval_every == 0 or step == a.steps:
            ev = {**evaluate(model, val, a.Q), "step": step, "ce": terms["ce"].item()}
            print(a.name, step, ev, flush=True)
            log.append(ev)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"{a.name}.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(a).items()}, "log": log}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
