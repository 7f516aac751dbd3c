"""TRecViT building blocks: the RG-LRU residual block (over time) and the ViT block (over tokens).

Parameter names and shapes equal the official PyTorch port (method.md §A.2) so official
state dicts load strictly. The layout differs: activations stay [B, T, N, C] end to end
(the official port rearranges to (b n) t c and back in every block), the scan has a
correct backward (`model.ops.scan`), attention is fused (`scaled_dot_product_attention`) and
the gates are plain batched matmuls.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F

from model.ops.scan import linear_scan

_MAX_SQRT_GRADIENT = 1000.0


class RecurrentBlockCache(NamedTuple):
    """Per-layer online state, in the official layout: tubes flattened as (b n)."""

    rg_lru_state: torch.Tensor  # [B*N, L] float32
    conv1d_state: torch.Tensor  # [B*N, 3, L]


def gelu_tanh(x: torch.Tensor) -> torch.Tensor:
    return F.gelu(x, approximate="tanh")


class RMSNorm(nn.Module):
    def __init__(self, width: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.scale = nn.Parameter(torch.zeros(width))  # stored as an offset from 1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = x.to(torch.promote_types(x.dtype, torch.float32))
        var = xf.square().mean(-1, keepdim=True)
        return (xf * torch.rsqrt(var + self.eps) * (self.scale.to(xf.dtype) + 1)).to(x.dtype)


class BlockDiagonalLinear(nn.Module):
    """H independent (L/H x L/H) linears; parameters w [H, L/H, L/H], b [H, L/H]."""

    def __init__(self, width: int, num_blocks: int, w_init_variance_scale: float = 1.0):
        super().__init__()
        if width % num_blocks:
            raise ValueError(f"lru_width {width} is not divisible by num_heads {num_blocks}")
        bw = width // num_blocks
        self.w = nn.Parameter(torch.randn(num_blocks, bw, bw) * math.sqrt(w_init_variance_scale / bw))
        self.b = nn.Parameter(torch.zeros(num_blocks, bw))


def _block_diag_pair(x: torch.Tensor, g1: BlockDiagonalLinear, g2: BlockDiagonalLinear):
    """Both RG-LRU gates in one batched matmul: returns (g1(x), g2(x)) shaped like x."""
    h, bw, _ = g1.w.shape
    shape = x.shape
    xh = x.reshape(-1, h, bw).transpose(0, 1)  # [H, M, bw]
    w = torch.cat([g1.w, g2.w], dim=-1)  # [H, bw, 2bw]
    b = torch.cat([g1.b, g2.b], dim=-1)[:, None, :]  # [H, 1, 2bw]
    out = torch.baddbmm(b.to(xh.dtype), xh, w.to(xh.dtype)).transpose(0, 1)  # [M, H, 2bw]
    return out[..., :bw].reshape(shape), out[..., bw:].reshape(shape)


class SqrtBoundDerivative(torch.autograd.Function):
    """sqrt with its derivative capped at 1000 (keeps bf16 training finite)."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.sqrt(x)

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        return grad / torch.sqrt(torch.clamp(4.0 * x, min=1.0 / _MAX_SQRT_GRADIENT**2))


class RGLRU(nn.Module):
    """Real-gated linear recurrent unit (method.md §A.5.4)."""

    def __init__(self, width: int, num_heads: int, forget_gate_clip: tuple[float, float] | None = None,
                 min_rad: float = 0.9, max_rad: float = 0.999):
        super().__init__()
        self.forget_gate_clip = forget_gate_clip
        # RecurrentGemma init: softplus(a_param) = -log(r), r ~ U on [min_rad^2, max_rad^2] in r^2,
        # so a = r^(8 * gate) starts with long memories.
        r2 = torch.rand(width) * (max_rad**2 - min_rad**2) + min_rad**2
        neg_log_r = -0.5 * torch.log(r2)
        self.a_param = nn.Parameter(torch.log(torch.expm1(neg_log_r)))
        self.input_gate = BlockDiagonalLinear(width, num_heads)
        self.a_gate = BlockDiagonalLinear(width, num_heads)

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None) -> torch.Tensor:
        """x [B, T, N, L]; h0 [B, N, L] float32 or None (fresh sequence: frame 0 resets)."""
        gate_x, gate_a = _block_diag_pair(x, self.input_gate, self.a_gate)
        acc = torch.promote_types(x.dtype, torch.float32)
        gate_x = torch.sigmoid(gate_x.to(acc))
        gate_a = torch.sigmoid(gate_a.to(acc))
        if self.forget_gate_clip is not None:
            gate_a = gate_a.clamp(*self.forget_gate_clip)
        log_a = -8.0 * gate_a * F.softplus(self.a_param.to(acc))
        a = torch.exp(log_a)
        multiplier = SqrtBoundDerivative.apply(1.0 - torch.exp(2.0 * log_a))
        if h0 is None:  # reset position: frame 0 of a fresh sequence skips the normalisation
            multiplier = torch.cat([torch.ones_like(multiplier[:, :1]), multiplier[:, 1:]], dim=1)
        return linear_scan(a, x.to(acc) * gate_x * multiplier, h0)


class CausalConv1D(nn.Module):
    """Depthwise causal conv over time, width 4: y_t = b + sum_k w[k] * u_{t-3+k}."""

    def __init__(self, width: int, temporal_width: int = 4, w_init_variance_scale: float = 0.01):
        super().__init__()
        self.w = nn.Parameter(torch.randn(temporal_width, width) * math.sqrt(w_init_variance_scale / temporal_width))
        self.b = nn.Parameter(torch.zeros(width))

    def forward(self, u: torch.Tensor, cache: torch.Tensor | None):
        """u [B, T, N, L]; cache [B, 3, N, L] (previous inputs) or None. Returns (y, new cache)."""
        k = self.w.shape[0]
        w = self.w.to(u.dtype)
        if cache is None:
            t = u.shape[1]
            y = torch.addcmul(self.b.to(u.dtype), u, w[k - 1])
            for j in range(1, min(k, t + 1)):
                if j < t:
                    y[:, j:] += u[:, :-j] * w[k - 1 - j]
            padded = torch.cat([u.new_zeros(u.shape[0], k - 1, *u.shape[2:]), u[:, -(k - 1):]], dim=1)
            return y, padded[:, -(k - 1):]
        padded = torch.cat([cache.to(u.dtype), u], dim=1)
        t = u.shape[1]
        y = self.b.to(u.dtype) + sum(padded[:, j:j + t] * w[j] for j in range(k))
        return y, padded[:, -(k - 1):]


class RecurrentBlock(nn.Module):
    def __init__(self, width: int, num_heads: int, lru_width: int, final_w_init_variance_scale: float = 1.0,
                 forget_gate_clip: tuple[float, float] | None = None):
        super().__init__()
        self.linear_y = nn.Linear(width, lru_width)
        self.linear_x = nn.Linear(width, lru_width)
        self.linear_out = nn.Linear(lru_width, width)
        self.conv_1d = CausalConv1D(lru_width)
        self.rg_lru = RGLRU(lru_width, num_heads, forget_gate_clip)
        for lin, scale in ((self.linear_y, 1.0), (self.linear_x, 1.0), (self.linear_out, final_w_init_variance_scale)):
            nn.init.normal_(lin.weight, std=math.sqrt(scale / lin.in_features))
            nn.init.zeros_(lin.bias)

    def forward(self, x: torch.Tensor, cache: RecurrentBlockCache | None):
        b, t, n, _ = x.shape
        lru = self.linear_x.out_features
        y = gelu_tanh(self.linear_y(x))
        u = self.linear_x(x)
        conv_cache = h0 = None
        if cache is not None:
            conv_cache = cache.conv1d_state.view(b, n, -1, lru).transpose(1, 2)
            h0 = cache.rg_lru_state.view(b, n, lru)
        u, conv_state = self.conv_1d(u, conv_cache)
        h = self.rg_lru(u, h0)  # [B, T, N, L] float32
        out = self.linear_out(h.to(y.dtype) * y)
        new_cache = RecurrentBlockCache(
            rg_lru_state=h[:, -1].reshape(b * n, lru),
            conv1d_state=conv_state.transpose(1, 2).reshape(b * n, -1, lru),
        )
        return out, new_cache


class Einsum(nn.Module):
    """GeGLU up-projection parameters: w [2, W, 4W], b [2, 1, 1, 4W] (official names)."""

    def __init__(self, width: int, expanded: int):
        super().__init__()
        self.w = nn.Parameter(torch.randn(2, width, expanded) / math.sqrt(width))
        self.b = nn.Parameter(torch.zeros(2, 1, 1, expanded))


class MLPBlock(nn.Module):
    def __init__(self, width: int, expanded: int, final_w_init_variance_scale: float = 1.0):
        super().__init__()
        self.ffw_up = Einsum(width, expanded)
        self.ffw_down = nn.Linear(expanded, width)
        nn.init.normal_(self.ffw_down.weight, std=math.sqrt(final_w_init_variance_scale / expanded))
        nn.init.zeros_(self.ffw_down.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w, b = self.ffw_up.w.to(x.dtype), self.ffw_up.b.to(x.dtype)
        gate = gelu_tanh(torch.matmul(x, w[0]) + b[0, 0, 0])
        return self.ffw_down(gate * (torch.matmul(x, w[1]) + b[1, 0, 0]))


class ResidualBlock(nn.Module):
    """Griffin/Hawk residual block: temporal mixing (RG-LRU) then a GeGLU MLP."""

    def __init__(self, width: int, num_heads: int, lru_width: int, final_w_init_variance_scale: float,
                 forget_gate_clip: tuple[float, float] | None = None):
        super().__init__()
        self.temporal_pre_norm = RMSNorm(width)
        self.recurrent_block = RecurrentBlock(width, num_heads, lru_width, final_w_init_variance_scale,
                                              forget_gate_clip)
        self.channel_pre_norm = RMSNorm(width)
        self.mlp_block = MLPBlock(width, 4 * width, final_w_init_variance_scale)

    def forward(self, x: torch.Tensor, cache: RecurrentBlockCache | None):
        h, cache = self.recurrent_block(self.temporal_pre_norm(x), cache)
        residual = h + x
        return self.mlp_block(self.channel_pre_norm(residual)) + residual, cache


class SelfAttention(nn.Module):
    """nn.MultiheadAttention's parameters (in_proj q|k|v, out_proj) on the fused SDPA kernel."""

    def __init__(self, width: int, num_heads: int):
        super().__init__()
        if width % num_heads:
            raise ValueError(f"width {width} is not divisible by num_heads {num_heads}")
        self.num_heads = num_heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * width, width))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * width))
        self.out_proj = nn.Linear(width, width)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.xavier_uniform_(self.out_proj.weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x [*lead, N, C]; attn_mask bool broadcastable to [*lead, 1, N, N] (True: query row may attend key column)."""
        *lead, n, c = x.shape
        h = self.num_heads
        qkv = F.linear(x, self.in_proj_weight, self.in_proj_bias).view(-1, n, 3, h, c // h)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each [M, H, N, d]
        if attn_mask is not None:
            attn_mask = attn_mask.expand(*lead, 1, n, n).reshape(-1, 1, n, n)
        out = attention(q, k, v, attn_mask)
        return self.out_proj(out.transpose(1, 2).reshape(*lead, n, c))


MATH_ATTENTION_MAX_TOKENS = 256  # CPU: up to this many tokens per frame, plain matmul-softmax-matmul attention


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Softmax attention, [M, H, N, d] -> [M, H, N, d]; mask bool (True: may attend) or None.

    On the CPU, for frames of up to `MATH_ATTENTION_MAX_TOKENS` tokens (the bundled model has 64 + 32), two
    batched matmuls and a float32 softmax beat the fused flash kernel: forward and backward 27 against 35 ms
    in float32 and 14 against 49 ms in bf16 at [64, 4, 96, 32] on 2 cores (bench/RESULTS.md). The scores
    [M, H, N, N] are kept for the backward, which is why long token counts (S-256: 1088) stay on the fused
    kernel, as every CUDA run does."""
    n = q.shape[-2]
    if q.device.type != "cpu" or n > MATH_ATTENTION_MAX_TOKENS:
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    scores = torch.matmul(q, k.transpose(-1, -2)).float() * (q.shape[-1] ** -0.5)
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return torch.matmul(torch.softmax(scores, dim=-1).to(v.dtype), v)


class ViTMLP(nn.Sequential):
    """Linear(W,4W), GELU (exact), Dropout, Linear(4W,W), Dropout: keys mlp.0 and mlp.3."""

    def __init__(self, width: int, hidden: int):
        super().__init__(nn.Linear(width, hidden), nn.GELU(), nn.Identity(), nn.Linear(hidden, width), nn.Identity())
        for lin in (self[0], self[3]):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.normal_(lin.bias, std=1e-6)


class ViTBlock(nn.Module):
    """torchvision EncoderBlock (pre-LN, eps 1e-6), attention over the tokens of one frame."""

    def __init__(self, width: int, num_heads: int):
        super().__init__()
        self.ln_1 = nn.LayerNorm(width, eps=1e-6)
        self.self_attention = SelfAttention(width, num_heads)
        self.ln_2 = nn.LayerNorm(width, eps=1e-6)
        self.mlp = ViTMLP(width, 4 * width)

    def forward(self, x: torch.Tensor, attn_mask: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.self_attention(self.ln_1(x), attn_mask)
        return x + self.mlp(self.ln_2(x))


class TRecViTBlock(nn.Module):
    def __init__(self, depth: int, width: int, num_heads: int, lru_width: int,
                 forget_gate_clip: tuple[float, float] | None = None):
        super().__init__()
        self.ssm_block = ResidualBlock(width, num_heads, lru_width, 2.0 / depth, forget_gate_clip)
        self.vit_block = ViTBlock(width, num_heads)

    def forward(self, x: torch.Tensor, cache: RecurrentBlockCache | None = None,
                attn_mask: torch.Tensor | None = None):
        """x [B, T, N, C] -> ([B, T, N, C], cache). SSM over T per token, attention over N per frame
        (restricted by attn_mask, see `SelfAttention`)."""
        x, cache = self.ssm_block(x, cache)
        return self.vit_block(x, attn_mask), cache
