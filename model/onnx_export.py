"""ONNX export of TAPNext's per-frame online step, with the recurrent state as flat tensors.

`export_online(model, "tapnext_online.onnx")` writes one graph that runs one frame of online
tracking (method.md §A.9); the caller owns the state and feeds it back every frame. Any TAPNext
size exports (depth, width, heads, LRU width, image size, coordinate bins come from the model).

Graph signature (D = depth, N = h*w + Q tubes, image tubes first, h*w = (H/8)*(W/8), L = lru_width;
B and Q are dynamic axes, H and W are fixed at the model's `image_size`):

  inputs
    frame          uint8   [B, H, W, 3]  RGB at the model resolution; scaled to [-1, 1] inside
                                         the graph (x / 127.5 - 1, as `model.Tracker`). Resizing
                                         a camera frame to H x W is the caller's job.
    query_points   float32 [B, Q, 3]     (t, x, y): absolute frame index, then x, y in pixels of
                                         the H x W frame (raster: pixel i spans [i, i+1)), the
                                         public convention of `model.Tracker` and `bootstap track`.
                                         The same tensor every frame.
    step           int64   []            index of this frame (0, 1, 2, ...).
    lru_state_{i}  float32 [B, N, L]     i = 0..D-1: RG-LRU hidden state of layer i
    conv_state_{i} float32 [B, N, 3, L]  last 3 inputs of layer i's causal conv (oldest first)
  outputs
    tracks         float32 [B, Q, 2]     (x, y) pixels of the H x W frame
    visible_logits float32 [B, Q]        visible <=> logit > 0
    certainty      float32 [B, Q]        §A.8 mass within 8 bins of the prediction;
                                         sigmoid(logit) * certainty > 0.5 is the certainty rule
    next_lru_state_{i}, next_conv_state_{i}   the state for step + 1, shapes as above

Start with all-zero state at step 0 (`initial_state`). Step 0 is the reset position of the
RG-LRU (the first frame of a fresh sequence skips the sqrt(1 - a^2) normalisation, §A.5.4), so the
graph selects it with `step == 0`; together with the zero conv cache this is exactly the
stateless first call of `TAPNext.forward`.

Queries at later frames are exact. Online, TAPNext shifts each query time by the step: a track
whose query frame is still ahead gets the learned unknown token [U], the query token at its frame,
the mask token after it (§A.4). Its tube runs from frame 0 on those [U] tokens (the RG-LRU reset is
per sequence, not per track) and takes part in every frame's attention like any other tube, so the
online run equals the offline run with the same query set (§A.9). The graph takes absolute query
times plus `step` and does the same shift, so every query of the clip must be in `query_points`
from step 0, as in the PyTorch online tracker (adding a track mid-stream is issue 17 §2). Query
times must be integers: the query token is chosen by an exact comparison (a non-integer time never
gets it), and the shift is done in float32 (exact up to 2^24 frames).

Both state tensors keep tubes on axis 1 ([B, N, ...], image tubes then one per query, in order),
the official per-tube layout with the batch axis split off.

Exporter: `torch.onnx.export(..., dynamo=True)` (torch.export + onnxscript), opset 18 by
default; `dynamo=False` selects the TorchScript exporter (same graph contract) as a fallback.
What the wrapper changes for export, all forward-identical (tests/test_onnx.py checks the numbers):

- the state is a flat list of tensors with a batch axis, not the official `TAPNextTrackingState`
  dataclass of `RecurrentBlockCache` named tuples with (b n)-flattened tubes and a Python-int step;
- the RG-LRU reset is a `where(step == 0, ...)` instead of `h0 is None` Python control flow, and
  the one-frame scan is `x + a * h` instead of the in-place `out=` loop and the autograd
  `SqrtBoundDerivative` (whose forward is a plain sqrt);
- the query positional embedding is the model's 4-neighbour gather (`TAPNext.query_embedding`),
  so the official 5-D `grid_sample` over a table copied per batch element (reported to break the
  exporters in google-deepmind/tapnet issues 79/84/143; not re-tested here) does not occur.
"""

from __future__ import annotations

import contextlib
import copy
import os
import warnings
from pathlib import Path
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from model.blocks import RecurrentBlockCache, ResidualBlock, _block_diag_pair, gelu_tanh
from model.heads import tracker_certainty
from model.tapnext import TAPNext, TAPNextTrackingState

DEFAULT_OPSET = 18
CERTAINTY_RADIUS = 8


def input_names(depth: int) -> list[str]:
    return ["frame", "query_points", "step"] + [n for i in range(depth) for n in (f"lru_state_{i}", f"conv_state_{i}")]


def output_names(depth: int) -> list[str]:
    return ["tracks", "visible_logits", "certainty"] + [
        n for i in range(depth) for n in (f"next_lru_state_{i}", f"next_conv_state_{i}")]


def _ssm_step(res: ResidualBlock, x: torch.Tensor, lru: torch.Tensor, conv: torch.Tensor, reset: torch.Tensor):
    """One frame of `ResidualBlock` with the state as tensors: x [B, 1, N, C], lru [B, N, L],
    conv [B, N, 3, L], reset bool []. Same operations, in the same order, as the model's cached path."""
    rb = res.recurrent_block
    h_in = res.temporal_pre_norm(x)
    y = gelu_tanh(rb.linear_y(h_in))
    u = rb.linear_x(h_in)  # [B, 1, N, L]
    # causal conv: y = b + sum_j w[j] * padded[j] over the window (cache || u)
    padded = torch.cat([conv.transpose(1, 2), u], dim=1)  # [B, 4, N, L]
    w = rb.conv_1d.w
    u = rb.conv_1d.b + sum(padded[:, j:j + 1] * w[j] for j in range(w.shape[0]))
    next_conv = padded[:, 1:].transpose(1, 2)
    # RG-LRU, one step from h0 = lru (zeros at the reset, where a * 0 adds nothing)
    lg = rb.rg_lru
    gate_x, gate_a = _block_diag_pair(u, lg.input_gate, lg.a_gate)
    gate_x, gate_a = torch.sigmoid(gate_x), torch.sigmoid(gate_a)
    if lg.forget_gate_clip is not None:
        gate_a = gate_a.clamp(*lg.forget_gate_clip)
    log_a = -8.0 * gate_a * F.softplus(lg.a_param)
    a = torch.exp(log_a)
    multiplier = torch.sqrt(1.0 - torch.exp(2.0 * log_a))
    multiplier = torch.where(reset, torch.ones_like(multiplier), multiplier)
    h = torch.addcmul(u * gate_x * multiplier, a, lru[:, None])  # [B, 1, N, L]
    out = rb.linear_out(h * y)
    residual = out + x
    x = res.mlp_block(res.channel_pre_norm(residual)) + residual
    return x, h[:, 0], next_conv


class OnlineStep(nn.Module):
    """TAPNext's online step on flat tensors (signature: module docstring). Wraps, does not copy."""

    def __init__(self, model: TAPNext):
        super().__init__()
        self.model = model  # activation checkpointing never applies: TAPNext.forward is not called

    def forward(self, frame: torch.Tensor, query_points: torch.Tensor, step: torch.Tensor, *state: torch.Tensor):
        m = self.model
        if len(state) != 2 * len(m.blocks):
            raise ValueError(f"expected {2 * len(m.blocks)} state tensors (lru, conv per layer), got {len(state)}")
        video = (frame.to(torch.float32) / 127.5 - 1.0)[:, None]  # [B, 1, H, W, 3], as Tracker._prep
        img, h, w = m._patchify(video)
        hw = h * w
        # (t, x, y) absolute -> (t - step, y, x): the model's online shift (TAPNext.forward)
        tq = query_points[..., :1] - step.to(torch.float32)
        q = torch.cat([tq, query_points[..., 2:3], query_points[..., 1:2]], dim=-1)
        point = m.embed_queries(1, q)
        x = torch.cat([img + m._video_pos_emb(h, w), point], dim=2)  # [B, 1, N, C]
        reset = step == 0
        next_state = []
        for i, blk in enumerate(m.blocks):
            x, lru, conv = _ssm_step(blk.ssm_block, x, state[2 * i], state[2 * i + 1], reset)
            x = blk.vit_block(x)
            next_state += [lru, conv]
        tracks, logits, vis = m.prediction_heads(m.encoder_norm(x[:, :, hw:]))
        cert = tracker_certainty(tracks / tracks.new_tensor(m.bin_size), logits, CERTAINTY_RADIUS, m.num_bins[0])
        tracks_xy = tracks[:, 0].flip(-1)
        return (tracks_xy, vis[:, 0, :, 0], cert[:, 0, :, 0], *next_state)


def state_shapes(model: TAPNext, batch: int, num_queries: int) -> list[tuple[int, ...]]:
    """Shapes of (lru_state_0, conv_state_0, lru_state_1, ...) for `batch` clips of `num_queries` tracks."""
    gh, gw = model.image_size[0] // model.patch_size[0], model.image_size[1] // model.patch_size[1]
    n, lru = gh * gw + num_queries, model.config.lru_width
    k = model.blocks[0].ssm_block.recurrent_block.conv_1d.w.shape[0] - 1
    return [s for _ in model.blocks for s in ((batch, n, lru), (batch, n, k, lru))]


def initial_state(model: TAPNext, batch: int, num_queries: int) -> list[np.ndarray]:
    """All-zero float32 state for step 0."""
    return [np.zeros(s, np.float32) for s in state_shapes(model, batch, num_queries)]


def state_from_torch(state: TAPNextTrackingState, batch: int) -> list[torch.Tensor]:
    """The flat graph state of a PyTorch online state (tubes (b n) -> [B, N, ...])."""
    out = []
    for c in state.hidden_state:
        out += [c.rg_lru_state.reshape(batch, -1, c.rg_lru_state.shape[-1]),
                c.conv1d_state.reshape(batch, -1, *c.conv1d_state.shape[1:])]
    return out


def state_to_torch(flat: Sequence[torch.Tensor], step: int, query_points_tyx: torch.Tensor) -> TAPNextTrackingState:
    """The PyTorch online state of a flat graph state (inverse of `state_from_torch`)."""
    caches = [RecurrentBlockCache(rg_lru_state=torch.as_tensor(flat[i]).flatten(0, 1),
                                  conv1d_state=torch.as_tensor(flat[i + 1]).flatten(0, 1))
              for i in range(0, len(flat), 2)]
    return TAPNextTrackingState(step=step, query_points=query_points_tyx, hidden_state=caches)


def example_inputs(model: TAPNext, batch: int = 1, num_queries: int = 8, step: int = 0, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    hs, ws = model.image_size
    frame = torch.randint(0, 256, (batch, hs, ws, 3), generator=g, dtype=torch.uint8)
    qp = torch.cat([torch.zeros(batch, num_queries, 1),
                    torch.rand(batch, num_queries, 1, generator=g) * ws,
                    torch.rand(batch, num_queries, 1, generator=g) * hs], -1)
    state = [torch.from_numpy(s) for s in initial_state(model, batch, num_queries)]
    return (frame, qp, torch.tensor(step, dtype=torch.int64), *state)


def metadata(model: TAPNext, exporter: str, opset: int) -> dict[str, str]:
    """What a runtime needs to drive the graph, stored in the ONNX file's metadata_props."""
    c = model.config
    gh, gw = c.image_size[0] // c.patch_size[0], c.image_size[1] // c.patch_size[1]
    return {"bootstap.graph": "tapnext_online_step", "bootstap.image_size": f"{c.image_size[0]},{c.image_size[1]}",
            "bootstap.image_tubes": str(gh * gw), "bootstap.depth": str(c.depth),
            "bootstap.lru_width": str(c.lru_width), "bootstap.conv_cache": str(state_shapes(model, 1, 0)[1][2]),
            "bootstap.num_bins": f"{c.num_bins[0]},{c.num_bins[1]}", "bootstap.exporter": exporter,
            "bootstap.opset": str(opset), "bootstap.query_points": "(t, x, y) pixels of the HxW frame",
            "bootstap.frame": "uint8 RGB [B, H, W, 3], scaled to [-1, 1] inside"}


def export_online(model: TAPNext, path: str | os.PathLike, opset: int = DEFAULT_OPSET, dynamo: bool = True,
                  num_queries: int = 8) -> Path:
    """Write the online-step graph to `path` (B and Q dynamic; `num_queries` only traces).

    The graph is float32: a model in another dtype is exported from a float32 copy. With the dynamo
    exporter, weights over 2 GB (the protobuf limit) go to an external data file beside `path`."""
    path = Path(path)
    with _eval_fp32(model) as m:
        _export(m, path, opset, dynamo, num_queries, metadata(m, "dynamo" if dynamo else "torchscript", opset))
    return path


@contextlib.contextmanager
def _eval_fp32(model: TAPNext):
    """The model in eval mode and float32 (a float32 copy if it is not), its mode restored after."""
    if any(p.dtype != torch.float32 for p in model.parameters()):
        model = copy.deepcopy(model).float()
    was_training = model.training
    try:
        yield model.eval()
    finally:
        model.train(was_training)


def _export(model: TAPNext, path: Path, opset: int, dynamo: bool, num_queries: int, meta: dict[str, str]) -> None:
    step_mod = OnlineStep(model).eval()
    depth = len(model.blocks)
    args = example_inputs(model, batch=2, num_queries=num_queries)
    names_in, names_out = input_names(depth), output_names(depth)
    path.parent.mkdir(parents=True, exist_ok=True)
    if dynamo:
        b, q = torch.export.Dim("batch", min=1), torch.export.Dim("queries", min=1)
        n = q + state_shapes(model, 1, 0)[0][1]  # tubes: image tubes + queries
        state_dims = tuple({0: b, 1: n} for _ in range(2 * depth))
        dyn = ({0: b}, {0: b, 1: q}, None, state_dims)  # *state is one (tuple) argument to torch.export
        with torch.no_grad(), warnings.catch_warnings():
            # "axis name ... will not be used": torch names the tube axis "queries + <image tubes>"
            warnings.filterwarnings("ignore", message=".*axis name.*will not be used")
            prog = torch.onnx.export(step_mod, args, dynamo=True, opset_version=opset, input_names=names_in,
                                     output_names=names_out, dynamic_shapes=dyn, optimize=True, verbose=False)
        prog.model.metadata_props.update(meta)
        prog.save(str(path))  # weights over 2 GB go to an external data file beside it
    else:
        axes = {"frame": {0: "batch"}, "query_points": {0: "batch", 1: "queries"}}
        axes.update({k: {0: "batch", 1: "tubes"} for k in names_in[3:] + names_out[3:]})
        axes.update({k: {0: "batch", 1: "queries"} for k in names_out[:3]})
        with torch.no_grad():
            torch.onnx.export(step_mod, args, str(path), dynamo=False, opset_version=opset, input_names=names_in,
                              output_names=names_out, dynamic_axes=axes)
        import onnx

        proto = onnx.load(str(path))
        for k, v in meta.items():
            proto.metadata_props.add(key=k, value=v)
        onnx.save(proto, str(path))


class OnnxOnlineTracker:
    """Drives an exported online graph in onnxruntime: `start(queries)` then one call per frame.

    Frames: uint8 [B, H, W, 3] (or [H, W, 3]) at the graph's image size; queries (t, x, y) in those
    pixels, [B, Q, 3] (or [Q, 3]). Returns (tracks [B, Q, 2] (x, y), visible_logits [B, Q],
    certainty [B, Q]) per frame, with the state kept here between calls.
    """

    def __init__(self, path: str | os.PathLike, threads: int | None = None, providers: Sequence[str] | None = None):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(str(path), opts, providers=list(providers or ["CPUExecutionProvider"]))
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("bootstap.graph") != "tapnext_online_step":
            raise ValueError(f"{path}: not a bootstap online-step graph (metadata bootstap.graph missing)")
        self.image_size = tuple(int(v) for v in meta["bootstap.image_size"].split(","))
        self.image_tubes, self.depth = int(meta["bootstap.image_tubes"]), int(meta["bootstap.depth"])
        self.lru_width, self.conv_cache = int(meta["bootstap.lru_width"]), int(meta["bootstap.conv_cache"])
        self.names = [i.name for i in self.session.get_inputs()]
        self.queries = self.state = None
        self.step = 0

    def start(self, queries_txy: np.ndarray) -> None:
        q = np.asarray(queries_txy, np.float32)
        self.queries = q[None] if q.ndim == 2 else q
        b, n = self.queries.shape[0], self.image_tubes + self.queries.shape[1]
        shapes = [(b, n, self.lru_width), (b, n, self.conv_cache, self.lru_width)] * self.depth
        self.state = [np.zeros(s, np.float32) for s in shapes]
        self.step = 0

    def __call__(self, frame: np.ndarray):
        if self.queries is None:
            raise RuntimeError("call start(queries) before the first frame")
        f = np.asarray(frame, np.uint8)
        f = f[None] if f.ndim == 3 else f
        out = self.session.run(None, dict(zip(self.names, [f, self.queries, np.array(self.step, np.int64),
                                                           *self.state])))
        self.state = out[3:]
        self.step += 1
        return out[0], out[1], out[2]


def verify_online(model: TAPNext, path: str | os.PathLike, num_frames: int = 4, num_queries: int = 4,
                  seed: int = 0) -> dict[str, float]:
    """Max |onnxruntime - PyTorch| over `num_frames` random frames of the online step, with one
    query per frame offset (later queries included): tracks (px), visible logits, certainty."""
    g = torch.Generator().manual_seed(seed)
    hs, ws = model.image_size
    frames = torch.randint(0, 256, (num_frames, 1, hs, ws, 3), generator=g, dtype=torch.uint8)
    tq = (torch.arange(num_queries) % num_frames).float()
    qp = torch.stack([tq, torch.rand(num_queries, generator=g) * ws, torch.rand(num_queries, generator=g) * hs], -1)
    runner = OnnxOnlineTracker(path)
    runner.start(qp[None].numpy())
    err = dict(tracks_px=0.0, visible_logits=0.0, certainty=0.0)
    state = None
    with torch.no_grad(), _eval_fp32(model) as m:
        for t in range(num_frames):
            video = frames[t, :, None].float() / 127.5 - 1.0
            tracks, logits, vis, state = m(video, qp[None][..., [0, 2, 1]] if state is None else None, state)
            cert = tracker_certainty(tracks / tracks.new_tensor(m.bin_size), logits, CERTAINTY_RADIUS,
                                     m.num_bins[0])
            o_tracks, o_vis, o_cert = runner(frames[t].numpy())
            for k, a, b in (("tracks_px", o_tracks, tracks[:, 0].flip(-1)), ("visible_logits", o_vis, vis[:, 0, :, 0]),
                            ("certainty", o_cert, cert[:, 0, :, 0])):
                err[k] = max(err[k], float(np.abs(a - b.numpy()).max()))
    return err
