"""ONNX export of the online step (model.onnx_export, `bootstap export --online`): onnxruntime vs PyTorch."""

import numpy as np
import pytest
import torch

pytest.importorskip("onnx")
pytest.importorskip("onnxscript")
ort = pytest.importorskip("onnxruntime")

from bootstap.cli import main as cli  # noqa: E402
from model import TAPNext  # noqa: E402
from model.checkpoint import export_checkpoint  # noqa: E402
from model.heads import tracker_certainty  # noqa: E402
from model.onnx_export import (OnlineStep, OnnxOnlineTracker, initial_state, input_names, output_names,  # noqa: E402
                               state_from_torch, state_to_torch)
from model.tracker import Tracker  # noqa: E402

SIZE, DEPTH, LRU = 32, 2, 32
T = 16
# (t, x, y) pixels of the 32x32 frame: two queries at frame 0, three at later frames (one on the last)
QUERIES = np.array([[0, 10.5, 20.25], [0, 3.0, 30.9], [5, 16.0, 16.0], [11, 28.7, 2.2], [15, 0.3, 8.0]], np.float32)


def tiny():
    torch.manual_seed(0)
    return TAPNext(image_size=(SIZE, SIZE), width=32, num_heads=2, lru_width=LRU, depth=DEPTH).eval()


def frames(t=T, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (t, SIZE, SIZE, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """One export for the module, through the CLI (the dynamo exporter, its onnxruntime self-check)."""
    d = tmp_path_factory.mktemp("onnx")
    model = tiny()
    export_checkpoint(model, d / "tiny.pt")
    out = d / "tiny_online.onnx"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli(["export", str(d / "tiny.pt"), str(out), "--online"])
    return model, out, rc, buf.getvalue()


@pytest.mark.slow  # the module's one dynamo export: 23-66 s
def test_cli_export_online_writes_a_checked_graph(exported):
    _, out, rc, stdout = exported
    assert rc == 0 and out.is_file()
    assert "dynamo exporter, opset 18" in stdout and "check (onnxruntime vs PyTorch" in stdout


@pytest.mark.slow  # the module's one dynamo export: 23-66 s
def test_graph_signature(exported):
    import onnx

    _, out, _, _ = exported
    proto = onnx.load(str(out))
    assert {o.domain or "ai.onnx": o.version for o in proto.opset_import}.get("ai.onnx") == 18
    T_ = onnx.TensorProto
    dims = lambda v: [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]  # noqa: E731
    ins = {i.name: (i.type.tensor_type.elem_type, dims(i)) for i in proto.graph.input}
    outs = {o.name: (o.type.tensor_type.elem_type, dims(o)) for o in proto.graph.output}
    assert list(ins) == input_names(DEPTH) and list(outs) == output_names(DEPTH)
    b, q = ins["query_points"][1][:2]
    assert isinstance(b, str) and isinstance(q, str)  # dynamic batch and query axes
    assert ins["frame"] == (T_.UINT8, [b, SIZE, SIZE, 3])
    assert ins["query_points"] == (T_.FLOAT, [b, q, 3]) and ins["step"] == (T_.INT64, [])
    n = ins["lru_state_0"][1][1]
    assert ins["lru_state_1"] == (T_.FLOAT, [b, n, LRU]) and ins["conv_state_1"] == (T_.FLOAT, [b, n, 3, LRU])
    assert outs["tracks"] == (T_.FLOAT, [b, q, 2]) and outs["certainty"] == (T_.FLOAT, [b, q])
    assert outs["next_conv_state_0"][1] == [b, n, 3, LRU]
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["bootstap.image_tubes"] == "16" and meta["bootstap.exporter"] == "dynamo"


def torch_online(model, video, queries_txy):
    """PyTorch online step by step: tracks (x, y) [T, Q, 2], visible logits and certainty [T, Q], last state."""
    qp = torch.from_numpy(queries_txy[:, [0, 2, 1]])[None]
    state, out = None, []
    with torch.no_grad():
        for f in video:
            v = torch.from_numpy(f).float()[None, None] / 127.5 - 1
            tracks, logits, vis, state = model(v, qp if state is None else None, state)
            cert = tracker_certainty(tracks / tracks.new_tensor(model.bin_size), logits, 8, model.num_bins[0])
            out.append((tracks[0, 0].flip(-1).numpy(), vis[0, 0, :, 0].numpy(), cert[0, 0, :, 0].numpy()))
    return [np.stack(o) for o in zip(*out)], state


def onnx_online(path, video, queries_txy):
    runner = OnnxOnlineTracker(path, threads=1)
    runner.start(queries_txy)
    out = [runner(f) for f in video]
    return [np.stack([o[i][0] for o in out]) for i in range(3)], runner


@pytest.mark.slow  # the module's one dynamo export: 23-66 s
def test_onnxruntime_matches_the_pytorch_online_tracker(exported):
    model, out, _, _ = exported
    video = frames()
    (tracks, vis, cert), runner = onnx_online(out, video, QUERIES)
    # the user-facing tracker (input pixels == model pixels here: frames are at the model size)
    ref = Tracker(model).track(video, QUERIES, online=True)
    track_err = np.abs(tracks.transpose(1, 0, 2) - ref.tracks).max()
    assert track_err < 1e-3, track_err
    (r_tracks, r_vis, r_cert), state = torch_online(model, video, QUERIES)
    assert np.abs(tracks - r_tracks).max() < 1e-3
    assert np.abs(vis - r_vis).max() < 1e-4 and np.abs(cert - r_cert).max() < 1e-4
    # the carried state is the PyTorch state, layer by layer
    for a, b in zip(runner.state, state_from_torch(state, 1)):
        assert np.abs(a - b.numpy()).max() < 1e-4
    # and the late queries (frames 5, 11, 15) equal the offline run with their query frames set
    with torch.no_grad():
        off = model(torch.from_numpy(video).float()[None] / 127.5 - 1, torch.from_numpy(QUERIES[:, [0, 2, 1]])[None])
    assert np.abs(tracks[:, 2:] - off[0][0, :, 2:].flip(-1).numpy()).max() < 1e-3
    assert np.abs(vis[:, 2:] - off[2][0, :, 2:, 0].numpy()).max() < 1e-4


@pytest.mark.slow  # the module's one dynamo export: 23-66 s
def test_dynamic_batch_and_queries(exported):
    _, out, _, _ = exported
    video = frames(t=3, seed=1)
    q1 = QUERIES[[0, 2]]
    (tracks, vis, _), _ = onnx_online(out, video, q1)  # Q = 2, B = 1
    runner = OnnxOnlineTracker(out, threads=1)
    runner.start(np.stack([q1, q1]))  # B = 2, same clip twice
    for t, f in enumerate(video):
        tr, v, _ = runner(np.stack([f, f]))
        assert np.abs(tr - tracks[t][None]).max() < 1e-4 and np.abs(v - vis[t][None]).max() < 1e-5


def test_wrapper_is_the_model_in_pytorch():
    """The export wrapper (flat state, step-selected reset) equals TAPNext.forward in PyTorch."""
    model = tiny()
    step_fn = OnlineStep(model)
    video = frames(t=4, seed=2)
    (r_tracks, r_vis, _), state = torch_online(model, video, QUERIES)
    flat = [torch.from_numpy(s) for s in initial_state(model, 1, len(QUERIES))]
    with torch.no_grad():
        for t, f in enumerate(video):
            tr, vis, _, *flat = step_fn(torch.from_numpy(f)[None], torch.from_numpy(QUERIES)[None],
                                        torch.tensor(t), *flat)
            assert torch.allclose(tr[0], torch.from_numpy(r_tracks[t]), atol=1e-5)
            assert torch.allclose(vis[0], torch.from_numpy(r_vis[t]), atol=1e-6)
    for a, b in zip(flat, state_from_torch(state, 1)):
        assert torch.allclose(a, b, atol=1e-6)
    # the flat state converts back: PyTorch continues from the graph's state as from its own
    nxt = torch.from_numpy(frames(t=1, seed=3)).float()[None] / 127.5 - 1
    qp = torch.from_numpy(QUERIES[:, [0, 2, 1]])[None]
    with torch.no_grad():
        a = model(nxt, None, state)
        b = model(nxt, None, state_to_torch(flat, len(video), qp))
    assert torch.equal(a[0], b[0]) and torch.equal(a[2], b[2]) and b[3].step == len(video) + 1


def test_cli_online_argument_errors(tmp_path, capsys):
    export_checkpoint(tiny(), tmp_path / "m.pt")
    assert cli(["export", str(tmp_path / "m.pt"), str(tmp_path / "m.onnx")]) == 2
    assert "needs --online" in capsys.readouterr().err
    assert cli(["export", str(tmp_path / "m.pt"), str(tmp_path / "m.onnx"), "--online", "--format", "torch"]) == 2
    assert cli(["export", str(tmp_path / "m.pt"), str(tmp_path / "m.pt2"), "--opset", "17"]) == 2


@pytest.mark.slow
def test_torchscript_exporter_and_bundled_model(tmp_path):
    """The TorchScript fallback at the tiny size, and the dynamo export of the bundled small model."""
    from model.onnx_export import export_online, verify_online
    from model.weights import SMALL_SYNTHETIC, load_model

    model = tiny()
    path = export_online(model, tmp_path / "ts.onnx", dynamo=False)
    err = verify_online(model, path, num_frames=6)
    assert err["tracks_px"] < 1e-3 and err["visible_logits"] < 1e-4
    if not SMALL_SYNTHETIC.is_file():
        pytest.skip("bundled model absent")
    small, _ = load_model()
    path = export_online(small, tmp_path / "small.onnx")
    err = verify_online(small, path, num_frames=6, num_queries=6)
    assert err["tracks_px"] < 1e-3 and err["visible_logits"] < 1e-4
