"""The RG-LRU time scan h_t = a_t * h_{t-1} + x_t, with an exact, division-free backward.

The official port's parallel scan (`pscan`) divides by the running product of `a` in its
backward pass and returns near-zero gradients once that product drops below 1e-5
(method.md §A.5.5). Here the forward is the plain sequential recurrence (the same
operations as the official eval-mode scan, so values agree bit for bit) and the backward
is the reverse recurrence of the adjoint:

    G_s = g_s + a_{s+1} * G_{s+1}        (g = dL/dh, G = dL/dh including the future)
    dL/dx_s = G_s,   dL/da_s = G_s * h_{s-1},   dL/dh0 = a_0 * G_0

Both directions are custom operators (`bootstap::linear_scan`, `bootstap::linear_scan_adjoint`):
`torch.compile` sees one opaque node per scan and keeps it in the graph (no break), while the
loops run as in eager mode, writing in place into one buffer. Traced into the graph instead, the
unrolled reverse loop became one fused inductor kernel that took a third of the compiled step on
the CPU (the issue's profile); opaque, it costs what it costs in eager mode.

Tensors are time-major on axis 1: a, x [B, T, ...]; h0 [B, ...] or None (zeros). The
recurrence accumulates in float32 at least, whatever the input dtype.
"""

from __future__ import annotations

from typing import Optional

import torch


def _scan_forward(a: torch.Tensor, x: torch.Tensor, h0: Optional[torch.Tensor]) -> torch.Tensor:
    y = torch.empty_like(x)
    h = h0
    for t in range(x.shape[1]):
        if h is None:
            y[:, t] = x[:, t]
        else:
            torch.addcmul(x[:, t], a[:, t], h, out=y[:, t])
        h = y[:, t]
    return y


@torch.library.custom_op("bootstap::linear_scan", mutates_args=())
def _scan(a: torch.Tensor, x: torch.Tensor, h0: Optional[torch.Tensor]) -> torch.Tensor:
    return _scan_forward(a, x, h0)


@_scan.register_fake
def _(a, x, h0):
    return torch.empty_like(x)


@torch.library.custom_op("bootstap::linear_scan_adjoint", mutates_args=())
def _adjoint(a: torch.Tensor, y: torch.Tensor, h0: Optional[torch.Tensor], grad_y: torch.Tensor,
             need_grad_a: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(dL/da, dL/dx) of the scan; dL/da is an empty tensor when not needed."""
    g = grad_y.contiguous().clone()
    for t in range(g.shape[1] - 2, -1, -1):
        g[:, t].addcmul_(a[:, t + 1], g[:, t + 1])
    if not need_grad_a:
        return a.new_empty(0), g
    grad_a = torch.empty_like(a)
    torch.mul(g[:, 1:], y[:, :-1], out=grad_a[:, 1:])
    if h0 is not None:
        torch.mul(g[:, 0], h0, out=grad_a[:, 0])
    else:
        grad_a[:, 0].zero_()
    return grad_a, g


@_adjoint.register_fake
def _(a, y, h0, grad_y, need_grad_a):
    g = torch.empty(grad_y.shape, dtype=grad_y.dtype, device=grad_y.device)
    return (torch.empty_like(a) if need_grad_a else a.new_empty(0)), g


def _setup_context(ctx, inputs, output):
    a, _, h0 = inputs
    ctx.has_h0 = h0 is not None
    ctx.save_for_backward(a, output, h0)


def _backward(ctx, grad_y):
    a, y, h0 = ctx.saved_tensors
    grad_a, g = _adjoint(a, y, h0 if ctx.has_h0 else None, grad_y, ctx.needs_input_grad[0])
    grad_h0 = a[:, 0] * g[:, 0] if ctx.has_h0 and ctx.needs_input_grad[2] else None
    return (grad_a if ctx.needs_input_grad[0] else None), g, grad_h0


_scan.register_autograd(_backward, setup_context=_setup_context)


def scan(a: torch.Tensor, x: torch.Tensor, h0: Optional[torch.Tensor] = None) -> torch.Tensor:
    """The scan operator in the inputs' dtype (differentiable; no casting): what `linear_scan` calls."""
    return _scan(a, x, h0)


def linear_scan(a: torch.Tensor, x: torch.Tensor, h0: Optional[torch.Tensor] = None) -> torch.Tensor:
    """All hidden states of h_t = a_t * h_{t-1} + x_t along axis 1 (float32 or wider)."""
    dtype = torch.promote_types(torch.promote_types(a.dtype, x.dtype), torch.float32)
    a, x = a.to(dtype), x.to(dtype)
    if h0 is not None:
        h0 = h0.to(dtype)
    return _scan(a, x, h0)


def reference_scan(a: torch.Tensor, x: torch.Tensor, h0: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Plain autograd recurrence (slow); the ground truth for tests."""
    h = torch.zeros_like(x[:, 0]) if h0 is None else h0
    out = []
    for t in range(x.shape[1]):
        h = a[:, t] * h + x[:, t]
        out.append(h)
    return torch.stack(out, dim=1)
