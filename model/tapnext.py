"""TAPNext: drop-in compatible with the official PyTorch port, for any size, and trainable.

Same constructor arguments, `forward(video, query_points=None, state=None)` contract and
state_dict keys as google-deepmind/tapnet `tapnet/tapnext/tapnext_torch.py` (method.md §A).
Differences (none changes the outputs of a loaded checkpoint beyond float rounding):

- real initialisation (RecurrentGemma-style for the LRU block), so a model trains from scratch;
- a correct, fast scan in training mode (the official pscan has wrong gradients, §A.5.5);
- the query positional embedding is gathered per query (4-neighbour bilinear, zero padding
  like `grid_sample`), not copied whole for every batch element on every forward;
- fused attention; activations stay [B, T, N, C]; activation checkpointing only when grads flow;
- `return_intermediates=True` also returns the shared heads applied after every block
  (the per-layer losses of the paper, §A.11);
- options that default off: forget-gate clipping and query-feature broadcasting (§H.1).

Coordinates: queries (t, y, x) and output tracks (y, x) are raster pixels of `image_size`
("model pixels"). The coordinate head has `num_bins` bins per axis (default 256 + 256, the
official head); they tile the model frame, so at 256x256 a bin is a pixel. At other sizes
the soft-argmax result is scaled by image_size / num_bins (the official port returns bin
units there, which disagree with its own query units).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.utils.checkpoint import checkpoint

from model.blocks import RecurrentBlockCache, TRecViTBlock
from model.heads import decode_tracks, make_head


def posemb_sincos_2d(h: int, w: int, width: int, temperature: float = 10_000.0) -> np.ndarray:
    """MoCo-v3 2-D sincos table [1, h*w, width]: (sin x, cos x, sin y, cos y) features, row-major."""
    if width % 4:
        raise ValueError(f"width must be a multiple of 4 for the sincos embedding, got {width}")
    y, x = np.mgrid[:h, :w]
    n = width // 4
    omega = 1.0 / temperature ** (np.arange(n) / (n - 1))
    xo = x.reshape(-1)[:, None] * omega[None]
    yo = y.reshape(-1)[:, None] * omega[None]
    return np.concatenate([np.sin(xo), np.cos(xo), np.sin(yo), np.cos(yo)], axis=1).astype(np.float32)[None]


@dataclasses.dataclass
class TAPNextTrackingState:
    """Online state (same fields as the official one)."""

    step: int
    query_points: torch.Tensor  # [B, Q, 3] (t, y, x), absolute frame indices
    hidden_state: list[RecurrentBlockCache] | None = None


class HeadOutputs(NamedTuple):
    tracks: torch.Tensor  # [B, T, Q, 2] (y, x)
    track_logits: torch.Tensor  # [B, T, Q, By + Bx]
    visible_logits: torch.Tensor  # [B, T, Q, 1]


@dataclasses.dataclass
class TAPNextConfig:
    """Everything needed to rebuild a TAPNext (stored in the project's checkpoints)."""

    image_size: tuple[int, int] = (256, 256)
    width: int = 768
    patch_size: tuple[int, int] = (8, 8)
    num_heads: int = 12
    lru_width: int = 768
    depth: int = 12
    use_checkpointing: bool = False
    forget_gate_clip: tuple[float, float] | None = None
    broadcast_query: bool = False
    num_bins: tuple[int, int] = (256, 256)
    pos_init: str = "normal"  # image_pos_emb init: normal (std 1/sqrt(W), as JAX) | sincos (aligned with the query PE)

    def build(self) -> "TAPNext":
        return TAPNext(**dataclasses.asdict(self))


class TAPNext(nn.Module):
    def __init__(self, image_size, width=768, patch_size=(8, 8), num_heads=12, lru_width=768, depth=12,
                 use_checkpointing=False, forget_gate_clip=None, broadcast_query=False, num_bins=(256, 256),
                 pos_init="normal"):
        super().__init__()
        image_size, patch_size = tuple(int(s) for s in image_size), tuple(int(s) for s in patch_size)
        if image_size[0] % patch_size[0] or image_size[1] % patch_size[1]:
            raise ValueError(f"image_size {image_size} is not divisible by patch_size {patch_size}")
        self.config = TAPNextConfig(image_size, width, patch_size, num_heads, lru_width, depth, use_checkpointing,
                                    tuple(forget_gate_clip) if forget_gate_clip is not None else None,
                                    broadcast_query, tuple(int(n) for n in num_bins), pos_init)
        self.num_bins = self.config.num_bins
        # model pixels per bin, per axis (1.0 at 256x256 with the default head)
        self.bin_size = (image_size[0] / self.num_bins[0], image_size[1] / self.num_bins[1])
        self.image_size, self.patch_size, self.width = image_size, patch_size, width
        self.use_checkpointing = use_checkpointing
        self.broadcast_query = broadcast_query
        self.lin_proj = nn.Conv2d(3, width, kernel_size=patch_size, stride=patch_size)
        self.blocks = nn.ModuleList(
            TRecViTBlock(depth, width, num_heads, lru_width, self.config.forget_gate_clip) for _ in range(depth))
        self.encoder_norm = nn.LayerNorm(width)
        std = 1.0 / math.sqrt(width)
        self.mask_token = nn.Parameter(torch.randn(1, 1, 1, width) * std)
        self.unknown_token = nn.Parameter(torch.randn(1, 1, width) * std)
        self.point_query_token = nn.Parameter(torch.randn(1, 1, 1, width) * std)
        gh, gw = image_size[0] // patch_size[0], image_size[1] // patch_size[1]
        if pos_init not in ("normal", "sincos"):
            raise ValueError(f"pos_init must be 'normal' or 'sincos', got {pos_init!r}")
        self.image_pos_emb = nn.Parameter(torch.randn(1, gh * gw, width) * std)
        self.register_buffer("query_pos_embed", torch.from_numpy(posemb_sincos_2d(*image_size, width)))
        if pos_init == "sincos":
            # each patch starts as the query embedding of its centre, so a query token and the image
            # tokens around it share one coordinate system from the first step
            ys, xs = torch.meshgrid(torch.arange(gh) * patch_size[0] + patch_size[0] / 2,
                                    torch.arange(gw) * patch_size[1] + patch_size[1] / 2, indexing="ij")
            with torch.no_grad():
                self.image_pos_emb.copy_(self.query_embedding(torch.stack([ys, xs], -1).reshape(1, -1, 2)))
        self.visible_head = make_head(width, 1)
        self.coordinate_head = make_head(width, sum(self.num_bins))

    # ------------------------------------------------------------------ tokens
    def _patchify(self, video: torch.Tensor) -> torch.Tensor:
        """[B, T, H, W, 3] -> [B, T, h*w, C]: the stride-8 conv as one matmul."""
        b, t, hh, ww, _ = video.shape
        ph, pw = self.patch_size
        if hh % ph or ww % pw:
            raise ValueError(f"frame size {ww}x{hh} (WxH) is not divisible by the patch size {pw}x{ph}")
        h, w = hh // ph, ww // pw
        patches = video.reshape(b, t, h, ph, w, pw, 3).permute(0, 1, 2, 4, 6, 3, 5).reshape(b, t, h * w, 3 * ph * pw)
        weight = self.lin_proj.weight.reshape(self.width, -1)
        return torch.nn.functional.linear(patches, weight, self.lin_proj.bias), h, w

    def _video_pos_emb(self, h: int, w: int) -> torch.Tensor:
        gh, gw = self.image_size[0] // self.patch_size[0], self.image_size[1] // self.patch_size[1]
        if (h, w) == (gh, gw):
            return self.image_pos_emb
        emb = self.image_pos_emb.reshape(1, gh, gw, self.width).permute(0, 3, 1, 2)
        emb = torch.nn.functional.interpolate(emb.float(), size=(h, w), mode="bicubic", align_corners=False)
        return emb.permute(0, 2, 3, 1).reshape(1, h * w, self.width).to(self.image_pos_emb.dtype)

    def query_embedding(self, yx: torch.Tensor) -> torch.Tensor:
        """Bilinear lookup of the sincos table at raster (y, x), zero outside: [B, Q, 2] -> [B, Q, C].

        Equals the official `grid_sample(align_corners=False, padding_mode='zeros')` lookup
        without materialising the table per batch element.
        """
        hs, ws = self.image_size
        table = self.query_pos_embed[0]
        p = yx.float() - 0.5
        p0 = torch.floor(p)
        frac = p - p0
        p0 = p0.long()
        out = 0
        for dy in (0, 1):
            for dx in (0, 1):
                r, c = p0[..., 0] + dy, p0[..., 1] + dx
                wgt = (frac[..., 0] if dy else 1 - frac[..., 0]) * (frac[..., 1] if dx else 1 - frac[..., 1])
                valid = (r >= 0) & (r < hs) & (c >= 0) & (c < ws)
                idx = (r.clamp(0, hs - 1) * ws + c.clamp(0, ws - 1))
                out = out + table[idx] * (wgt * valid)[..., None]
        return out.to(table.dtype)

    def embed_queries(self, t: int, query_points: torch.Tensor) -> torch.Tensor:
        """Point tokens [B, T, Q, C]: [U] before the query frame, query token at it, [M] after."""
        tq = query_points[..., 0]  # [B, Q], relative to the first frame of this chunk
        frames = torch.arange(t, device=query_points.device, dtype=tq.dtype)[None, :, None]
        unknown = frames < tq[:, None, :]
        in_chunk = (tq >= 0) & (tq < t)
        at_query = (frames == tq.long().clamp(0, t - 1)[:, None, :].to(tq.dtype)) & in_chunk[:, None, :] & ~unknown
        pe = self.query_embedding(query_points[..., 1:])[:, None]  # [B, 1, Q, C]
        query_tok = self.point_query_token + pe
        mask_tok = self.mask_token + pe if self.broadcast_query else self.mask_token
        tokens = torch.where(at_query[..., None], query_tok, mask_tok)
        return torch.where(unknown[..., None], self.unknown_token[:, :, None], tokens)

    @staticmethod
    def attention_mask(hw: int, hidden_points: torch.Tensor) -> torch.Tensor:
        """[B, Q] hidden flags -> bool [B, 1, 1, N, N] (N = hw + Q): key j is seen by query i unless j is
        hidden and i is not (hidden tokens see everything; image tokens are never hidden)."""
        b = hidden_points.shape[0]
        hidden = torch.cat([hidden_points.new_zeros(b, hw, dtype=torch.bool), hidden_points.bool()], 1)
        return (~hidden[:, None, :] | hidden[:, :, None])[:, None, None]

    # ------------------------------------------------------------------ heads
    def prediction_heads(self, x: torch.Tensor) -> HeadOutputs:
        with torch.autocast(x.device.type, enabled=False):
            x = x.to(torch.promote_types(self.coordinate_head[0].weight.dtype, torch.float32))
            track_logits = self.coordinate_head(x)
            tracks = decode_tracks(track_logits, self.num_bins[0])
            if self.bin_size != (1.0, 1.0):
                tracks = tracks * tracks.new_tensor(self.bin_size)
            return HeadOutputs(tracks, track_logits, self.visible_head(x))

    # ------------------------------------------------------------------ forward
    def forward(self, video, query_points=None, state=None, return_intermediates=False, hidden_points=None):
        """video [B, T, H, W, 3] in [-1, 1]; query_points [B, Q, 3] (t, y, x) model pixels.

        Returns (tracks [B,T,Q,2] (y,x), track_logits, visible_logits [B,T,Q,1], state), plus a
        list of HeadOutputs for every block (before the final norm) when return_intermediates.
        hidden_points [B, Q] bool: point tokens no other token attends to (they still attend to
        every token, themselves included), so they change nothing else; None: all are seen.
        The online session (`model.online`) uses them for its unknown-token template tube.
        """
        b, t = video.shape[:2]
        img, h, w = self._patchify(video)
        hw = h * w
        step = 0
        if state is not None:
            if query_points is None:
                query_points = state.query_points
            step = state.step
            query_points = torch.cat([query_points[..., :1] - step, query_points[..., 1:]], dim=-1)
        if query_points is None:
            raise ValueError("query_points are required on the first call (no state)")
        point = self.embed_queries(t, query_points.to(torch.promote_types(img.dtype, torch.float32)))
        x = torch.cat([img + self._video_pos_emb(h, w), point.to(img.dtype)], dim=2)
        caches = state.hidden_state if state is not None and state.hidden_state is not None else [None] * len(self.blocks)
        if len(caches) != len(self.blocks):
            raise ValueError(f"state has {len(caches)} layers, the model has {len(self.blocks)}")
        mask = None if hidden_points is None else self.attention_mask(hw, hidden_points.to(x.device))
        new_caches, intermediates = [], []
        remat = self.use_checkpointing and torch.is_grad_enabled()
        for blk, cache in zip(self.blocks, caches):
            if remat:
                x, c = checkpoint(blk, x, cache, mask, use_reentrant=False)
            else:
                x, c = blk(x, cache, mask)
            new_caches.append(c)
            if return_intermediates:
                intermediates.append(self.prediction_heads(x[:, :, hw:]))
        heads = self.prediction_heads(self.encoder_norm(x[:, :, hw:]))
        new_state = TAPNextTrackingState(
            step=step + t,
            query_points=state.query_points if state is not None else query_points,
            hidden_state=new_caches,
        )
        if return_intermediates:
            return (*heads, new_state, intermediates)
        return (*heads, new_state)
