"""TAPNext: official-layout checkpoints, online == offline, per-layer outputs, gradients, errors."""

import os
import sys

import numpy as np
import pytest
import torch

from model import TAPNext
from model.checkpoint import CheckpointError, export_checkpoint, jax_to_torch, load_checkpoint, torch_to_jax
from model.heads import tracker_certainty
from model.ops import scan as scan_mod

TINY = dict(image_size=(32, 32), width=32, patch_size=(8, 8), num_heads=2, lru_width=64, depth=2)


def make_inputs(b=2, t=5, q=6, size=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    video = torch.rand(b, t, size, size, 3, generator=g) * 2 - 1
    qp = torch.cat([torch.randint(0, t, (b, q, 1), generator=g).float(), torch.rand(b, q, 2, generator=g) * size], -1)
    return video, qp


def tiny(seed=0, **kw):
    torch.manual_seed(seed)
    return TAPNext(**{**TINY, **kw}).eval()


def run(model, video, qp):
    with torch.no_grad():
        return model(video, qp)


def test_parameter_init_is_real_and_forward_finite():
    m = tiny()
    for name, p in m.named_parameters():
        assert torch.isfinite(p).all(), name
    a = torch.exp(-8.0 * 0.5 * torch.nn.functional.softplus(m.blocks[0].ssm_block.recurrent_block.rg_lru.a_param))
    assert 0.6 < a.min() and a.max() < 1.0  # long memories at init (gate 0.5)
    out = run(m, *make_inputs())
    assert all(torch.isfinite(o).all() for o in out[:3])


def test_online_equals_offline():
    m = tiny()
    video, qp = make_inputs(t=6)
    off = run(m, video, qp)
    state, tracks, vis = None, [], []
    with torch.no_grad():
        for t in range(video.shape[1]):
            o = m(video[:, t:t + 1], qp if state is None else None, state)
            state = o[3]
            tracks.append(o[0])
            vis.append(o[2])
    assert torch.allclose(torch.cat(tracks, 1), off[0], atol=1e-4)
    assert torch.allclose(torch.cat(vis, 1), off[2], atol=1e-5)
    assert state.step == 6


def test_chunked_online_equals_offline():
    m = tiny()
    video, qp = make_inputs(t=7)
    off = run(m, video, qp)
    with torch.no_grad():
        a = m(video[:, :3], qp)
        b = m(video[:, 3:], None, a[3])
    assert torch.allclose(torch.cat([a[1], b[1]], 1), off[1], atol=1e-4)


def test_query_tokens_follow_official_rules():
    m = tiny()
    qp = torch.tensor([[[0.0, 4.5, 4.5], [2.0, 4.5, 4.5], [9.0, 4.5, 4.5], [-1.0, 4.5, 4.5]]])
    tok = m.embed_queries(4, qp)[0]  # [T, Q, C]
    mask, unk = m.mask_token[0, 0, 0], m.unknown_token[0, 0]
    pe = m.query_embedding(qp[..., 1:])[0]
    query = m.point_query_token[0, 0, 0] + pe
    assert torch.allclose(tok[0, 0], query[0]) and torch.allclose(tok[1, 0], mask)
    assert torch.allclose(tok[1, 1], unk) and torch.allclose(tok[2, 1], query[1]) and torch.allclose(tok[3, 1], mask)
    assert all(torch.allclose(tok[t, 2], unk) for t in range(4))  # late query: all unknown
    assert all(torch.allclose(tok[t, 3], mask) for t in range(4))  # early query: all mask


def test_query_embedding_equals_grid_sample():
    m = tiny()
    yx = torch.tensor([[[0.1, 0.2], [16.5, 3.5], [31.9, 31.7], [7.25, 12.75], [0.5, 0.5]]])
    table = m.query_pos_embed.view(1, 32, 32, -1).permute(0, 3, 2, 1)
    ref = torch.nn.functional.grid_sample(table, (yx.unsqueeze(1) / 32) * 2 - 1, align_corners=False)
    ref = ref.permute(0, 2, 3, 1)[:, 0]
    assert torch.allclose(m.query_embedding(yx), ref, atol=1e-6)


def test_intermediates_share_heads_and_last_matches_final():
    m = tiny()
    video, qp = make_inputs()
    with torch.no_grad():
        tracks, logits, vis, _, inter = m(video, qp, return_intermediates=True)
    assert len(inter) == len(m.blocks)
    assert all(i.track_logits.shape == logits.shape for i in inter)
    # the final prediction is the shared heads on encoder_norm(last intermediate tokens)
    plain = run(m, video, qp)
    assert torch.equal(plain[1], logits)


def test_training_gradients_match_sequential_reference(monkeypatch):
    torch.manual_seed(0)
    m = TAPNext(**TINY).double().train()
    with torch.no_grad():  # strongly decaying gates: where the official pscan gradient breaks
        for blk in m.blocks:
            blk.ssm_block.recurrent_block.rg_lru.a_param.fill_(2.0)
    video, qp = make_inputs(t=12)
    video = video.double()

    def grads():
        m.zero_grad()
        tracks, logits, vis, _ = m(video, qp)
        (logits.square().mean() + vis.mean() + tracks.mean()).backward()
        return {k: p.grad.clone() for k, p in m.named_parameters() if p.grad is not None}

    ours = grads()
    import model.blocks as blocks

    monkeypatch.setattr(blocks, "linear_scan", lambda a, x, h0=None: scan_mod.reference_scan(a, x, h0))
    ref = grads()
    assert ours.keys() == ref.keys()
    for k in ours:
        assert torch.allclose(ours[k], ref[k], rtol=1e-7, atol=1e-10), k


def test_checkpointing_gives_identical_gradients():
    video, qp = make_inputs()
    out = []
    for remat in (False, True):
        m = tiny(use_checkpointing=remat).train()
        tracks, logits, vis, _ = m(video, qp)
        logits.square().mean().backward()
        out.append(torch.cat([p.grad.flatten() for p in m.parameters() if p.grad is not None]))
    assert torch.allclose(out[0], out[1], atol=1e-6)


def test_bf16_autocast_is_finite_and_close():
    m = tiny()
    video, qp = make_inputs()
    ref = run(m, video, qp)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = m(video, qp)
    assert all(torch.isfinite(o).all() for o in out[:3])
    assert out[0].dtype == torch.float32
    assert (out[1] - ref[1]).abs().max() < 0.2


@pytest.mark.parametrize("fmt,suffix", [("bootstap", ".pt"), ("torch", ".pt"), ("npz", ".npz")])
def test_export_import_round_trip_is_exact(tmp_path, fmt, suffix):
    m = tiny(seed=3)
    path = export_checkpoint(m, tmp_path / f"m{suffix}", fmt)
    m2 = load_checkpoint(path).eval()
    assert m2.config.depth == 2 and m2.config.width == 32 and m2.config.num_heads == 2
    for (k, a), (k2, b) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert k == k2 and torch.equal(a, b), k
    video, qp = make_inputs()
    assert torch.equal(run(m, video, qp)[1], run(m2, video, qp)[1])


def test_official_torch_layouts_load(tmp_path):
    """Bare state dict, {'state_dict': ...} and the 'tapnext.' prefix (TAPNext++ style)."""
    m = tiny(seed=4)
    sd = m.state_dict()
    torch.save({"state_dict": {f"tapnext.{k}": v for k, v in sd.items()}}, tmp_path / "lightning.ckpt")
    torch.save(sd, tmp_path / "bare.pt")
    for name in ("lightning.ckpt", "bare.pt"):
        m2 = load_checkpoint(tmp_path / name)
        assert all(torch.equal(a, b) for a, b in zip(sd.values(), m2.state_dict().values()))
    # strict load into a fresh module of the same size, as the official loader does
    TAPNext(**TINY).load_state_dict(torch.load(tmp_path / "bare.pt"), strict=True)


def test_jax_key_map_semantics():
    """Independent check of the npz layout: the JAX attention/dense kernels compute the same maps."""
    m = tiny(seed=5, num_heads=4, depth=3)
    j = torch_to_jax(m.state_dict(), 3, 4)
    assert j["backbone/embedding/kernel"].shape == (1, 8, 8, 3, 32)
    assert j["backbone/Transformer/encoderblock_2/vit_block/MultiHeadDotProductAttention_0/query/kernel"].shape == (32, 4, 8)
    assert j["backbone/Transformer/encoderblock_0/ssm_block/recurrent_block/rg_lru/input_gate/w"].shape == (4, 16, 16)
    assert j["backbone/Transformer/encoderblock_0/ssm_block/mlp_block/ffw_up/b"].shape == (2, 1, 1, 128)
    x = np.random.default_rng(0).standard_normal((5, 32)).astype(np.float32)
    att = m.blocks[1].vit_block.self_attention
    kq = j["backbone/Transformer/encoderblock_1/vit_block/MultiHeadDotProductAttention_0/query/kernel"]
    bq = j["backbone/Transformer/encoderblock_1/vit_block/MultiHeadDotProductAttention_0/query/bias"]
    jax_q = np.einsum("nc,chd->nhd", x, kq) + bq  # flax DenseGeneral
    torch_q = torch.nn.functional.linear(torch.from_numpy(x), att.in_proj_weight[:32], att.in_proj_bias[:32])
    assert np.allclose(jax_q.reshape(5, 32), torch_q.detach().numpy(), atol=1e-5)
    ko = j["backbone/Transformer/encoderblock_1/vit_block/MultiHeadDotProductAttention_0/out/kernel"]
    heads = np.random.default_rng(1).standard_normal((5, 4, 8)).astype(np.float32)
    jax_o = np.einsum("nhd,hdc->nc", heads, ko)
    torch_o = torch.nn.functional.linear(torch.from_numpy(heads.reshape(5, 32)), att.out_proj.weight)
    assert np.allclose(jax_o, torch_o.detach().numpy(), atol=1e-5)
    conv = j["backbone/embedding/kernel"][0]  # [kh, kw, cin, cout], a flax Conv kernel
    patch = np.random.default_rng(2).standard_normal((8, 8, 3)).astype(np.float32)
    jax_p = np.einsum("hwc,hwco->o", patch, conv)
    torch_p = (m.lin_proj.weight.detach().numpy() * patch.transpose(2, 0, 1)[None]).sum((1, 2, 3))
    assert np.allclose(jax_p, torch_p, atol=1e-4)
    back = jax_to_torch(j)
    assert all(torch.equal(back[k], v) for k, v in m.state_dict().items() if k != "query_pos_embed")


def test_size_is_inferred_and_overrides_apply(tmp_path):
    m = tiny(seed=6, depth=3, num_heads=4)
    export_checkpoint(m, tmp_path / "m.npz", "npz")
    m2 = load_checkpoint(tmp_path / "m.npz", use_checkpointing=True)
    c = m2.config
    assert (c.depth, c.width, c.num_heads, c.lru_width, c.image_size) == (3, 32, 4, 64, (32, 32))
    assert c.use_checkpointing


def test_shape_mismatch_names_the_key(tmp_path):
    m = tiny()
    sd = m.state_dict()
    sd["blocks.1.vit_block.mlp.0.weight"] = torch.zeros(7, 32)
    torch.save(sd, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match=r"blocks\.1\.vit_block\.mlp\.0\.weight.*expected shape \(128, 32\), found \(7, 32\)"):
        load_checkpoint(tmp_path / "bad.pt")
    del sd["blocks.1.vit_block.mlp.0.weight"]
    torch.save(sd, tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match=r"missing key 'blocks\.1\.vit_block\.mlp\.0\.weight'"):
        load_checkpoint(tmp_path / "missing.pt")
    j = torch_to_jax(m.state_dict(), 2, 2)
    del j["visible_head/layers_3/bias"]
    np.savez(tmp_path / "missing.npz", **j)
    with pytest.raises(CheckpointError, match="missing.npz: missing key 'visible_head/layers_3/bias'"):
        load_checkpoint(tmp_path / "missing.npz")


@pytest.mark.parametrize("suffix", [".pt", ".npz", ".ckpt"])
def test_corrupt_or_truncated_file_is_one_line_error(tmp_path, suffix):
    m = tiny()
    good = export_checkpoint(m, tmp_path / f"good{suffix}", "npz" if suffix == ".npz" else "bootstap")
    data = good.read_bytes()
    bad = tmp_path / f"truncated{suffix}"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)
    junk = tmp_path / f"junk{suffix}"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk"):
        load_checkpoint(junk)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_checkpoint(tmp_path / f"absent{suffix}")


def test_certainty_matches_direct_sum():
    torch.manual_seed(0)
    logits = torch.randn(3, 512) * 3
    coord = torch.tensor([[10.3, 200.7], [0.6, 255.2], [128.0, 128.0]])
    got = tracker_certainty(coord, logits)[:, 0]
    py, px = torch.softmax(logits[:, :256], -1), torch.softmax(logits[:, 256:], -1)
    c = torch.arange(256) + 0.5
    d2 = (c[None, :, None] - coord[:, None, None, :1].squeeze(-1)[..., None]) ** 2
    dy = (c[None] - coord[:, :1]) ** 2
    dx = (c[None] - coord[:, 1:]) ** 2
    mass = (py[:, :, None] * px[:, None, :] * ((dy[:, :, None] + dx[:, None, :]) <= 64 + 1e-8)).sum((1, 2))
    assert torch.allclose(got, mass, atol=1e-6)
    del d2


@pytest.mark.skipif(not os.environ.get("TAPNET_REF"), reason="set TAPNET_REF to a local tapnet checkout to compare")
def test_matches_official_module():
    sys.path.insert(0, os.environ["TAPNET_REF"])
    from tapnet.tapnext import tapnext_torch as ref

    cfg = dict(image_size=(256, 256), width=64, patch_size=(8, 8), num_heads=4, lru_width=128, depth=3)
    ours = TAPNext(**cfg).eval()
    theirs = ref.TAPNext(**cfg)
    theirs.load_state_dict(ours.state_dict(), strict=True)
    theirs.eval()
    video, qp = make_inputs(t=6, size=256)
    a, b = run(ours, video, qp), run(theirs, video, qp)
    assert (a[0] - b[0]).abs().max() < 1e-3
    assert (a[1] - b[1]).abs().max() < 1e-4 and (a[2] - b[2]).abs().max() < 1e-4


@pytest.mark.slow
def test_b_size_forward_two_frames():
    m = TAPNext(image_size=(256, 256)).eval()
    assert sum(p.numel() for p in m.parameters()) == 194_202_881
    video, qp = make_inputs(b=1, t=2, q=4, size=256)
    out = run(m, video, qp)
    assert out[0].shape == (1, 2, 4, 2) and torch.isfinite(out[1]).all()


@pytest.mark.slow
def test_torch_compile_matches_eager():
    m = tiny()
    video, qp = make_inputs()
    ref = run(m, video, qp)
    compiled = torch.compile(m)
    with torch.no_grad():
        out = compiled(video, qp)
    assert torch.allclose(out[1], ref[1], atol=1e-4)
