"""The training scan equals the sequential recurrence in values and gradients (float64)."""

import pytest
import torch

from model.scan import _LinearScan, linear_scan, reference_scan


@pytest.mark.parametrize("T", [1, 2, 48, 250])
@pytest.mark.parametrize("with_h0", [False, True])
@pytest.mark.parametrize("decay", ["mild", "strong"])
def test_scan_matches_sequential(T, with_h0, decay):
    g = torch.Generator().manual_seed(T)
    shape = (2, T, 3, 5)
    lo, hi = (0.9, 0.999) if decay == "mild" else (0.05, 0.6)  # strong: running product underflows 1e-5
    a = (torch.rand(shape, generator=g, dtype=torch.float64) * (hi - lo) + lo).requires_grad_()
    x = torch.randn(shape, generator=g, dtype=torch.float64).requires_grad_()
    h0 = torch.randn(2, 3, 5, generator=g, dtype=torch.float64).requires_grad_() if with_h0 else None
    w = torch.randn(shape, generator=g, dtype=torch.float64)

    # the autograd Function directly: linear_scan() itself casts to float32 for the model
    y = _LinearScan.apply(a, x, h0)
    y_ref = reference_scan(a, x, h0)
    assert torch.allclose(y, y_ref, rtol=1e-12, atol=1e-12)
    grads = torch.autograd.grad((y * w).sum(), [a, x] + ([h0] if with_h0 else []))
    grads_ref = torch.autograd.grad((y_ref * w).sum(), [a, x] + ([h0] if with_h0 else []))
    for got, ref in zip(grads, grads_ref):
        assert torch.allclose(got, ref, rtol=1e-10, atol=1e-12)


def test_scan_gradient_survives_strong_decay():
    """The official pscan's backward collapses to ~0 here; ours equals the reverse recurrence."""
    T = 48
    a = torch.full((1, T, 1), 0.3, dtype=torch.float64, requires_grad=True)
    x = torch.ones(1, T, 1, dtype=torch.float64, requires_grad=True)
    y = _LinearScan.apply(a, x, None)
    (gx,) = torch.autograd.grad(y[:, -1].sum(), [x])
    # dL/dx_s = prod_{r>s} a_r = 0.3^(T-1-s): exact, including the tiny early values
    expected = 0.3 ** torch.arange(T - 1, -1, -1, dtype=torch.float64)
    assert torch.allclose(gx[0, :, 0], expected, rtol=1e-12, atol=0)
    assert gx[0, 0, 0] > 0  # 0.3^47 ~ 2.7e-25, not flushed to zero


def test_scan_float32_accumulation_for_bf16_inputs():
    a = torch.rand(1, 8, 4).to(torch.bfloat16)
    x = torch.randn(1, 8, 4).to(torch.bfloat16)
    y = linear_scan(a, x)
    assert y.dtype == torch.float32
    assert torch.allclose(y, reference_scan(a.float(), x.float()), atol=1e-6)
