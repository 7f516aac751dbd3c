"""The training scan equals the sequential recurrence in values and gradients (float64)."""

import pytest
import torch

from model.ops.scan import linear_scan, reference_scan, scan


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

    # the operator directly: linear_scan() itself casts to float32 for the model
    y = scan(a, x, h0)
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
    y = scan(a, x, None)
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


def test_scan_operators_pass_opcheck():
    """The custom operators' fake (meta) kernels, schemas and autograd registration agree with their real
    kernels (torch.library.opcheck): what torch.compile relies on to keep each scan one opaque node."""
    g = torch.Generator().manual_seed(1)
    a = (torch.rand(2, 9, 3, generator=g) * 0.5 + 0.45).requires_grad_()
    x = torch.randn(2, 9, 3, generator=g).requires_grad_()
    h0 = torch.randn(2, 3, generator=g).requires_grad_()
    for args in ((a, x, None), (a, x, h0)):
        torch.library.opcheck(torch.ops.bootstap.linear_scan.default, args)
    y = scan(a, x, h0).detach()
    torch.library.opcheck(torch.ops.bootstap.linear_scan_adjoint.default, (a.detach(), y, h0.detach(), torch.randn_like(y), True))


def test_compiled_scan_equals_eager_bit_for_bit():
    """Compiled, the scan is an opaque operator running the same loops: values and gradients identical."""
    g = torch.Generator().manual_seed(2)
    a = (torch.rand(2, 17, 3, generator=g) * 0.5 + 0.45).requires_grad_()
    x = torch.randn(2, 17, 3, generator=g).requires_grad_()
    h0 = torch.randn(2, 3, generator=g).requires_grad_()
    w = torch.randn(2, 17, 3, generator=g)

    def f(a, x, h0):
        return (scan(torch.sigmoid(a), x * 2, h0) * w).sum()

    eager = torch.autograd.grad(f(a, x, h0), [a, x, h0])
    compiled_f = torch.compile(f, backend="aot_eager", fullgraph=True)
    compiled = torch.autograd.grad(compiled_f(a, x, h0), [a, x, h0])
    for e, c in zip(eager, compiled):
        assert torch.equal(e, c)


@pytest.mark.slow
def test_compiled_model_is_one_graph_and_matches_eager():
    import torch._dynamo as dynamo

    from model import TAPNext

    torch.manual_seed(0)
    m = TAPNext(image_size=(32, 32), width=32, patch_size=(8, 8), num_heads=2, lru_width=32, depth=2)
    video = torch.rand(1, 6, 32, 32, 3) * 2 - 1
    q = torch.tensor([[[0.0, 10.0, 12.0], [2.0, 20.0, 5.0]]])
    explained = dynamo.explain(m)(video, q)
    assert explained.graph_break_count == 0, [str(b.reason)[:200] for b in explained.break_reasons]
    dynamo.reset()
    got = torch.compile(m)(video, q)[0]
    assert torch.allclose(got, m(video, q)[0], atol=1e-4)
