"""The RG-LRU time scan h_t = a_t * h_{t-1} + x_t, with an exact, division-free backward.

The official port's parallel scan (`pscan`) divides by the running product of `a` in its
backward pass and returns near-zero gradients once that product drops below 1e-5
(method.md §A.5.5). Here the forward is the plain sequential recurrence (the same
operations as the official eval-mode scan, so values agree bit for bit) and the backward
is the reverse recurrence of the adjoint:

    G_s = g_s + a_{s+1} * G_{s+1}        (g = dL/dh, G = dL/dh including the future)
    dL/dx_s = G_s,   dL/da_s = G_s * h_{s-1},   dL/dh0 = a_0 * G_0

Tensors are time-major on axis 1: a, x [B, T, ...]; h0 [B, ...] or None (zeros). The
recurrence accumulates in float32 at least, whatever the input dtype.
"""

from __future__ import annotations

import torch


def _scan_forward(a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor | None) -> torch.Tensor:
    y = torch.empty_like(x)
    h = h0
    for t in range(x.shape[1]):
        if h is None:
            y[:, t] = x[:, t]
        else:
            torch.addcmul(x[:, t], a[:, t], h, out=y[:, t])
        h = y[:, t]
    return y


def _scan_forward_functional(a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor | None) -> torch.Tensor:
    """`_scan_forward` without `out=` writes (torch.compile traces it as one graph); the same values."""
    hs, h = [], h0
    for t in range(x.shape[1]):
        h = x[:, t] if h is None else torch.addcmul(x[:, t], a[:, t], h)
        hs.append(h)
    return torch.stack(hs, 1)


def _adjoint_functional(a: torch.Tensor, grad_y: torch.Tensor) -> torch.Tensor:
    """G_s = g_s + a_{s+1} G_{s+1} without in-place writes; the same values as the in-place loop."""
    n = grad_y.shape[1]
    gs = [grad_y[:, n - 1]]
    for t in range(n - 2, -1, -1):
        gs.append(torch.addcmul(grad_y[:, t], a[:, t + 1], gs[-1]))
    return torch.stack(gs[::-1], 1)


class _LinearScan(torch.autograd.Function):
    @staticmethod
    def forward(ctx, a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor | None) -> torch.Tensor:
        y = (_scan_forward_functional if torch.compiler.is_compiling() else _scan_forward)(a, x, h0)
        ctx.has_h0 = h0 is not None
        ctx.save_for_backward(a, y, h0 if h0 is not None else y.new_empty(0))
        return y

    @staticmethod
    def backward(ctx, grad_y: torch.Tensor):
        a, y, h0 = ctx.saved_tensors
        if torch.compiler.is_compiling():
            return _backward_functional(ctx, a, y, h0, grad_y)
        g = grad_y.contiguous().clone()
        for t in range(g.shape[1] - 2, -1, -1):
            g[:, t].addcmul_(a[:, t + 1], g[:, t + 1])
        grad_a = None
        if ctx.needs_input_grad[0]:
            grad_a = torch.empty_like(a)
            torch.mul(g[:, 1:], y[:, :-1], out=grad_a[:, 1:])
            if ctx.has_h0:
                torch.mul(g[:, 0], h0, out=grad_a[:, 0])
            else:
                grad_a[:, 0].zero_()
        grad_h0 = a[:, 0] * g[:, 0] if ctx.has_h0 and ctx.needs_input_grad[2] else None
        return grad_a, g, grad_h0


def _backward_functional(ctx, a, y, h0, grad_y):
    g = _adjoint_functional(a, grad_y)
    grad_a = None
    if ctx.needs_input_grad[0]:
        first = g[:, :1] * h0[:, None] if ctx.has_h0 else torch.zeros_like(g[:, :1])
        grad_a = torch.cat([first, g[:, 1:] * y[:, :-1]], 1)
    grad_h0 = a[:, 0] * g[:, 0] if ctx.has_h0 and ctx.needs_input_grad[2] else None
    return grad_a, g, grad_h0


def linear_scan(a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor | None = None) -> torch.Tensor:
    """All hidden states of h_t = a_t * h_{t-1} + x_t along axis 1 (float32 or wider)."""
    dtype = torch.promote_types(torch.promote_types(a.dtype, x.dtype), torch.float32)
    a, x = a.to(dtype), x.to(dtype)
    if h0 is not None:
        h0 = h0.to(dtype)
    if torch.is_grad_enabled() and (a.requires_grad or x.requires_grad or (h0 is not None and h0.requires_grad)):
        return _LinearScan.apply(a, x, h0)
    return (_scan_forward_functional if torch.compiler.is_compiling() else _scan_forward)(a, x, h0)


def reference_scan(a: torch.Tensor, x: torch.Tensor, h0: torch.Tensor | None = None) -> torch.Tensor:
    """Plain autograd recurrence (slow); the ground truth for tests."""
    h = torch.zeros_like(x[:, 0]) if h0 is None else h0
    out = []
    for t in range(x.shape[1]):
        h = a[:, t] * h + x[:, t]
        out.append(h)
    return torch.stack(out, dim=1)
