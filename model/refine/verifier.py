"""A learned verifier of refined labels (after Track-On-R's, which picks among teachers' candidates per frame).

Per label there are three candidates on the clean frames the refinement reads: the network's point, its
refinement, and Lucas-Kanade chained from the query point (`model.refine.choice.lk_tracks`). A small MLP shared by
the candidates reads, per candidate, what the matcher knows there (`FEATURES`) and predicts P(the candidate lies
within 2 px of the truth); it is trained where the truth is known (`scripts/verifier_audit.py`). On the audit the
single refined track stays the best teacher, and P(refined) is a better keep rule than the match score
(docs/results.md §5.11): `pseudo_label.verifier`.
"""

from __future__ import annotations

import io
import os

import numpy as np
import torch

from model.files import AtomicFile
from model.refine.choice import lk_tracks, template_scores

CANDIDATES = ("network", "refined", "lucas-kanade")
# per candidate: its ZNCC with the query's template and its margin over the other two's; log(1 + its distance in
# px) to the first and the second of the other two (in CANDIDATES order); the refinement's chain score; the
# network's P(visible); (t - t_query) / T; its distance to the frame's edge / 20 px (in [-1, 1]); which it is
FEATURES = ("zncc", "zncc_margin", "log_dist_a", "log_dist_b", "chain_score", "visible", "age", "edge",
            "is_network", "is_refined", "is_lk")
BUNDLED = os.path.join(os.path.dirname(os.path.dirname(__file__)), "weights", "verifier.pt")


def features(gray: torch.Tensor, queries: torch.Tensor, raw: torch.Tensor, refined: torch.Tensor,
             score: torch.Tensor, visible: torch.Tensor, hw: torch.Tensor, template: int) -> torch.Tensor:
    """[B, T, Q, 3, F] features of the candidates (`CANDIDATES` order) of every label.

    gray [B, T, H, W]: the (smoothed) frames the matcher read; queries (t, x, y) [B, Q, 3], raw and refined (x, y)
    [B, T, Q, 2] in their pixels; score [B, T, Q] the refinement's chain score; visible [B, T, Q] the network's
    P(visible); hw [B, 2] each clip's real (h, w)."""
    g8 = gray.clamp(0, 255).round().to(torch.uint8).cpu().numpy()
    lk = torch.from_numpy(np.stack([lk_tracks(g8[i], queries[i].cpu().numpy()) for i in range(len(g8))])).to(raw)
    cands = torch.stack([raw.float(), refined.float(), lk.float()], 3)  # [B, T, Q, 3, 2]
    b, t, q = raw.shape[:3]
    z = torch.stack([template_scores(gray.float(), cands[..., c, :], queries.float(), template) for c in range(3)], -1)
    d = (cands[..., :, None, :] - cands[..., None, :, :]).norm(dim=-1)  # [B, T, Q, 3, 3]
    h, w = hw[:, 0].float()[:, None, None, None], hw[:, 1].float()[:, None, None, None]
    x, y = cands[..., 0], cands[..., 1]
    edge = torch.minimum(torch.minimum(x, y), torch.minimum(w - x, h - y))  # < 0: past the frame's edge
    tq = queries[..., 0].round()
    age = (torch.arange(t, device=raw.device, dtype=torch.float32)[None, :, None] - tq[:, None, :]) / t
    rows = []
    for c in range(3):
        o = [k for k in range(3) if k != c]
        onehot = [torch.full_like(score, float(c == k)) for k in range(3)]
        rows.append(torch.stack([z[..., c], z[..., c] - z[..., o].amax(-1), torch.log1p(d[..., c, o[0]]),
                                 torch.log1p(d[..., c, o[1]]), score.float(), visible.float(), age.expand(b, t, q),
                                 edge[..., c].clamp(-20, 20) / 20, *onehot], -1))
    return torch.stack(rows, 3)


class Verifier:
    """P(within 2 px) of each candidate from its `features`: an MLP (two hidden layers) on standardized inputs."""

    def __init__(self, net: torch.nn.Sequential, mean: torch.Tensor, std: torch.Tensor):
        self.net, self.mean, self.std = net.eval(), mean, std

    @staticmethod
    def _net(hidden: int) -> torch.nn.Sequential:
        f = len(FEATURES)
        return torch.nn.Sequential(torch.nn.Linear(f, hidden), torch.nn.GELU(), torch.nn.Linear(hidden, hidden),
                                   torch.nn.GELU(), torch.nn.Linear(hidden, 1))

    @classmethod
    def fit(cls, feat: torch.Tensor, good: torch.Tensor, seed: int = 0, hidden: int = 32, steps: int = 600):
        """Full-batch Adam on the binary cross-entropy of features [N, 3, F] against good [N, 3] (bool)."""
        gen = torch.Generator().manual_seed(seed)
        x = feat.reshape(-1, feat.shape[-1]).float()
        mean, std = x.mean(0), x.std(0).clamp_min(1e-6)
        net = cls._net(hidden)
        with torch.no_grad():
            for p in net.parameters():
                p.copy_(torch.randn(p.shape, generator=gen) * (p.shape[-1] ** -0.5 if p.dim() > 1 else 0.0))
        y = good.reshape(-1).float()
        opt = torch.optim.Adam(net.parameters(), lr=1e-2, weight_decay=1e-4)
        for _ in range(steps):
            loss = torch.nn.functional.binary_cross_entropy_with_logits(net((x - mean) / std)[:, 0], y)
            opt.zero_grad()
            loss.backward()
            opt.step()
        return cls(net, mean, std)

    @torch.no_grad()
    def __call__(self, feat: torch.Tensor) -> torch.Tensor:
        """features [..., 3, F] -> P(within 2 px) [..., 3]."""
        x = (feat.float().to(self.mean.device) - self.mean) / self.std
        return torch.sigmoid(self.net(x)[..., 0])

    def save(self, path) -> None:
        buf = io.BytesIO()
        torch.save({"features": list(FEATURES), "hidden": self.net[0].out_features, "state": self.net.state_dict(),
                    "mean": self.mean, "std": self.std}, buf)
        with AtomicFile(path) as f:
            f.write(buf.getvalue())

    @classmethod
    def load(cls, path=None) -> "Verifier":
        """A verifier saved by `save`; None or "bundled": the one shipped (`model/weights/verifier.pt`)."""
        path = BUNDLED if path in (None, "bundled") else str(path)
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
            if d["features"] != list(FEATURES):
                raise ValueError(f"its features {d['features']} are not this code's {list(FEATURES)}")
            net = cls._net(int(d["hidden"]))
            net.load_state_dict(d["state"])
        except (OSError, KeyError, RuntimeError, ValueError, TypeError) as e:
            raise ValueError(f"pseudo_label.verifier: {path}: not a verifier ({e})") from None
        return cls(net, d["mean"], d["std"])
