"""Checkpoint I/O: official JAX `.npz`, official torch `.pt`/`.ckpt`, and the project's own format.

Every key is checked for presence and shape (a mismatch names the key and both shapes),
sizes are inferred from the weights when the file does not carry a configuration, and a
corrupt or truncated file fails with one line naming the file. The JAX key map follows
method.md §C.2 for any depth, width, head count and LRU width.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from model.files import atomic_write
from model.tapnext import TAPNext, TAPNextConfig

PROJECT_FORMAT = "bootstap.tapnext"
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"  # the bundled checkpoints
DEFAULT_WEIGHTS = WEIGHTS_DIR / "ego-long.pt"  # what runs when no checkpoint is given (README, the model cards)
BUNDLED = "bundled:"  # `bundled:ego-small` names model/weights/ego-small.pt wherever the command runs
FORMATS = ("bootstap", "torch", "npz")
_BUFFERS = ("query_pos_embed",)


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or does not fit the model."""


# ----------------------------------------------------------------------------- JAX key map
_HEAD_LAYERS = {0: "dense", 1: "norm", 3: "dense", 4: "norm", 6: "dense"}


def _jax_block_keys(i: int, prefix: str = "backbone/Transformer") -> str:
    return f"{prefix}/encoderblock_{i}"


def torch_to_jax(sd: Mapping[str, torch.Tensor], depth: int, num_heads: int) -> dict[str, np.ndarray]:
    """Official torch state dict -> flat JAX npz dict (method.md §C.2, any size)."""
    f = {k: v.detach().float().cpu().numpy() for k, v in sd.items()}
    out: dict[str, np.ndarray] = {}
    out["backbone/embedding/kernel"] = f["lin_proj.weight"].transpose(2, 3, 1, 0)[None]
    out["backbone/embedding/bias"] = f["lin_proj.bias"]
    for name in ("mask_token", "point_query_token", "unknown_token"):
        out[f"backbone/{name}"] = f[name]
    out["backbone/pos_embedding"] = f["image_pos_emb"]
    out["backbone/Transformer/encoder_norm/scale"] = f["encoder_norm.weight"]
    out["backbone/Transformer/encoder_norm/bias"] = f["encoder_norm.bias"]
    for i in range(depth):
        tp, jp = f"blocks.{i}.", _jax_block_keys(i)
        for key, val in f.items():
            if key.startswith(tp + "ssm_block."):
                sub = key[len(tp + "ssm_block."):]
                jkey = f"{jp}/ssm_block/" + re.sub("weight", "kernel", sub.replace(".", "/"))
                out[jkey] = val.T if "weight" in sub else val
        v = tp + "vit_block."
        vp = f"{jp}/vit_block/"
        out[vp + "LayerNorm_0/scale"], out[vp + "LayerNorm_0/bias"] = f[v + "ln_1.weight"], f[v + "ln_1.bias"]
        out[vp + "LayerNorm_1/scale"], out[vp + "LayerNorm_1/bias"] = f[v + "ln_2.weight"], f[v + "ln_2.bias"]
        out[vp + "MlpBlock_0/Dense_0/kernel"], out[vp + "MlpBlock_0/Dense_0/bias"] = f[v + "mlp.0.weight"].T, f[v + "mlp.0.bias"]
        out[vp + "MlpBlock_0/Dense_1/kernel"], out[vp + "MlpBlock_0/Dense_1/bias"] = f[v + "mlp.3.weight"].T, f[v + "mlp.3.bias"]
        w_in, b_in = f[v + "self_attention.in_proj_weight"], f[v + "self_attention.in_proj_bias"]
        width = w_in.shape[1]
        d = width // num_heads
        for j, name in enumerate(("query", "key", "value")):
            out[vp + f"MultiHeadDotProductAttention_0/{name}/kernel"] = w_in[j * width:(j + 1) * width].T.reshape(width, num_heads, d)
            out[vp + f"MultiHeadDotProductAttention_0/{name}/bias"] = b_in[j * width:(j + 1) * width].reshape(num_heads, d)
        out[vp + "MultiHeadDotProductAttention_0/out/kernel"] = f[v + "self_attention.out_proj.weight"].T.reshape(num_heads, d, width)
        out[vp + "MultiHeadDotProductAttention_0/out/bias"] = f[v + "self_attention.out_proj.bias"]
    for head in ("visible_head", "coordinate_head"):
        for idx, kind in _HEAD_LAYERS.items():
            if kind == "dense":
                out[f"{head}/layers_{idx}/kernel"] = f[f"{head}.{idx}.weight"].T
            else:
                out[f"{head}/layers_{idx}/scale"] = f[f"{head}.{idx}.weight"]
            out[f"{head}/layers_{idx}/bias"] = f[f"{head}.{idx}.bias"]
    return out


def jax_to_torch(ckpt: Mapping[str, np.ndarray], path: str = "<npz>") -> dict[str, torch.Tensor]:
    """Flat JAX npz dict -> official torch state dict (without the query_pos_embed buffer)."""

    def get(key: str) -> np.ndarray:
        if key not in ckpt:
            raise CheckpointError(f"{path}: missing key {key!r}")
        return np.asarray(ckpt[key], dtype=np.float32)

    sd: dict[str, np.ndarray] = {}
    sd["lin_proj.weight"] = get("backbone/embedding/kernel")[0].transpose(3, 2, 0, 1)
    sd["lin_proj.bias"] = get("backbone/embedding/bias")
    for name in ("mask_token", "point_query_token", "unknown_token"):
        sd[name] = get(f"backbone/{name}")
    sd["image_pos_emb"] = get("backbone/pos_embedding")
    sd["encoder_norm.weight"] = get("backbone/Transformer/encoder_norm/scale")
    sd["encoder_norm.bias"] = get("backbone/Transformer/encoder_norm/bias")
    for i in range(_count_jax_blocks(ckpt)):
        jp, tp = _jax_block_keys(i), f"blocks.{i}."
        ssm_prefix = f"{jp}/ssm_block/"
        for key in ckpt:
            if key.startswith(ssm_prefix):
                sub = key[len(ssm_prefix):]
                tkey = re.sub("kernel", "weight", sub).replace("/", ".")
                val = get(key)
                sd[tp + "ssm_block." + tkey] = val.T if "kernel" in sub else val
        vp, v = f"{jp}/vit_block/", tp + "vit_block."
        sd[v + "ln_1.weight"], sd[v + "ln_1.bias"] = get(vp + "LayerNorm_0/scale"), get(vp + "LayerNorm_0/bias")
        sd[v + "ln_2.weight"], sd[v + "ln_2.bias"] = get(vp + "LayerNorm_1/scale"), get(vp + "LayerNorm_1/bias")
        sd[v + "mlp.0.weight"], sd[v + "mlp.0.bias"] = get(vp + "MlpBlock_0/Dense_0/kernel").T, get(vp + "MlpBlock_0/Dense_0/bias")
        sd[v + "mlp.3.weight"], sd[v + "mlp.3.bias"] = get(vp + "MlpBlock_0/Dense_1/kernel").T, get(vp + "MlpBlock_0/Dense_1/bias")
        att = vp + "MultiHeadDotProductAttention_0/"
        kernels = [get(att + f"{n}/kernel") for n in ("query", "key", "value")]
        width = kernels[0].shape[0]
        sd[v + "self_attention.in_proj_weight"] = np.concatenate([k.reshape(width, -1).T for k in kernels], 0)
        sd[v + "self_attention.in_proj_bias"] = np.concatenate([get(att + f"{n}/bias").reshape(-1) for n in ("query", "key", "value")])
        sd[v + "self_attention.out_proj.weight"] = get(att + "out/kernel").reshape(-1, width).T
        sd[v + "self_attention.out_proj.bias"] = get(att + "out/bias").reshape(-1)
    for head in ("visible_head", "coordinate_head"):
        for idx, kind in _HEAD_LAYERS.items():
            if kind == "dense":
                sd[f"{head}.{idx}.weight"] = get(f"{head}/layers_{idx}/kernel").T
            else:
                sd[f"{head}.{idx}.weight"] = get(f"{head}/layers_{idx}/scale")
            sd[f"{head}.{idx}.bias"] = get(f"{head}/layers_{idx}/bias")
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in sd.items()}


def _count_jax_blocks(ckpt: Mapping[str, Any]) -> int:
    ids = {int(m.group(1)) for k in ckpt if (m := re.search(r"encoderblock_(\d+)/", k))}
    return max(ids) + 1 if ids else 0


# ----------------------------------------------------------------------------- size inference
def infer_config(sd: Mapping[str, torch.Tensor], path: str = "<state dict>") -> TAPNextConfig:
    """Model size from official-layout weights (torch names)."""
    try:
        width, _, ph, pw = sd["lin_proj.weight"].shape
        depth = 1 + max(int(m.group(1)) for k in sd if (m := re.match(r"blocks\.(\d+)\.", k)))
        lru_width = sd["blocks.0.ssm_block.recurrent_block.linear_x.weight"].shape[0]
        num_heads = sd["blocks.0.ssm_block.recurrent_block.rg_lru.input_gate.w"].shape[0]
        tokens = sd["image_pos_emb"].shape[1]
        nb2 = sd["coordinate_head.6.weight"].shape[0]
    except (KeyError, ValueError) as e:
        raise CheckpointError(f"{path}: not a TAPNext state dict (cannot infer the size: {e})") from None
    if "query_pos_embed" in sd:
        side = int(round(sd["query_pos_embed"].shape[1] ** 0.5))
        image_size = (side, side)
    else:
        g = int(round(tokens**0.5))
        if g * g != tokens:
            raise CheckpointError(f"{path}: image_pos_emb has {tokens} tokens, not a square grid; pass image_size=")
        image_size = (g * ph, g * pw)
    return TAPNextConfig(image_size=image_size, width=width, patch_size=(ph, pw), num_heads=num_heads,
                         lru_width=lru_width, depth=depth, num_bins=(nb2 // 2, nb2 - nb2 // 2))


def load_state_dict_checked(model: TAPNext, sd: Mapping[str, torch.Tensor], path: str) -> None:
    """Copy `sd` into `model`, failing on a missing, unexpected or mis-shaped key (named)."""
    expected = model.state_dict()
    for key, ref in expected.items():
        if key in _BUFFERS and key not in sd:
            continue  # the sincos table is a function of the size; rebuilt, not stored
        if key not in sd:
            raise CheckpointError(f"{path}: missing key {key!r} (expected shape {tuple(ref.shape)})")
        if tuple(sd[key].shape) != tuple(ref.shape):
            raise CheckpointError(f"{path}: key {key!r}: expected shape {tuple(ref.shape)}, found {tuple(sd[key].shape)}")
    unexpected = sorted(set(sd) - set(expected))
    if unexpected:
        raise CheckpointError(f"{path}: unexpected key {unexpected[0]!r} ({len(unexpected)} unexpected in all)")
    full = dict(expected)
    full.update({k: v for k, v in sd.items()})
    model.load_state_dict(full, strict=True)


# ----------------------------------------------------------------------------- reading
def _read_raw(path: Path) -> tuple[str, dict[str, Any]]:
    """(kind, payload) where kind is 'npz', 'bootstap' or 'torch'."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return "npz", {k: z[k] for k in z.files}
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except CheckpointError:
        raise
    except Exception as e:  # corrupt, truncated or foreign file: one line naming it
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {msg})") from None
    if isinstance(obj, dict) and obj.get("format") == PROJECT_FORMAT:
        return "bootstap", obj
    if isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path}: not a TAPNext checkpoint (no state dict of tensors inside)")
    return "torch", {k.removeprefix("tapnext."): v for k, v in obj.items()}


def resolve(checkpoint: str | os.PathLike | None) -> Path:
    """The file a checkpoint name means: None -> the bundled default, `bundled:NAME` -> model/weights/NAME.pt
    (a one-line error naming the bundled choices), anything else -> that path."""
    if checkpoint is None or not str(checkpoint):
        if not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"no checkpoint given and the bundled model {DEFAULT_WEIGHTS} is absent")
        return DEFAULT_WEIGHTS
    text = str(checkpoint)
    if not text.startswith(BUNDLED):
        return Path(checkpoint)
    name = text[len(BUNDLED):].removesuffix(".pt")
    path = WEIGHTS_DIR / f"{name}.pt"
    if not path.is_file():
        have = ", ".join(sorted(BUNDLED + p.stem for p in WEIGHTS_DIR.glob("*.pt"))) or "none"
        raise FileNotFoundError(f"model.checkpoint={text}: no bundled model {path.name} (bundled: {have})")
    return path


def load_checkpoint(path: str | os.PathLike | None = None, **overrides: Any) -> TAPNext:
    """The one way to load a model: any supported checkpoint file (this project's .pt, the official torch .pt
    or JAX .npz), `bundled:NAME` (model/weights/NAME.pt), or None for the bundled default. `overrides` replace
    config fields (e.g. use_checkpointing=True, forget_gate_clip=(0.0, 0.1), or image_size= for an npz)."""
    path = resolve(path)
    kind, payload = _read_raw(path)
    if kind == "bootstap":
        cfg_dict = dict(payload["config"])
        sd = payload["state_dict"]
    else:
        sd = jax_to_torch(payload, str(path)) if kind == "npz" else payload
        cfg_dict = dataclasses.asdict(infer_config(sd, str(path)))
    return build_from_config(cfg_dict, sd, str(path), **overrides)


def build_from_config(cfg_dict: Mapping[str, Any], sd: Mapping[str, torch.Tensor], path: str,
                      **overrides: Any) -> TAPNext:
    """A TAPNext from a stored config dict (lists allowed for tuple fields) and its state dict."""
    unknown = set(overrides) - {f.name for f in dataclasses.fields(TAPNextConfig)}
    if unknown:
        raise CheckpointError(f"{path}: unknown model option(s) {sorted(unknown)}")
    cfg_dict = {**cfg_dict, **overrides}
    for key in ("image_size", "patch_size", "num_bins", "forget_gate_clip"):
        if cfg_dict.get(key) is not None:
            cfg_dict[key] = tuple(cfg_dict[key])
    try:
        model = TAPNextConfig(**cfg_dict).build()
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: cannot build the model from its configuration ({e})") from None
    load_state_dict_checked(model, sd, path)
    return model


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The `meta` dict of a project checkpoint ({} for official files)."""
    kind, payload = _read_raw(Path(path))
    return dict(payload.get("meta", {})) if kind == "bootstap" else {}


# ----------------------------------------------------------------------------- writing
BeforeReplace = Callable[[Path], None]


def export_checkpoint(model: TAPNext, path: str | os.PathLike, format: str = "bootstap",
                      meta: Mapping[str, Any] | None = None, before_replace: BeforeReplace | None = None) -> Path:
    """Write `model` as 'bootstap' (project: config + weights, no derived buffers), 'torch'
    (the official state dict, query_pos_embed included, loads strictly into the official
    TAPNext) or 'npz' (the official JAX layout). Weights are written in float32."""
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    path = Path(path)
    sd = {k: v.detach().float().cpu().contiguous() for k, v in model.state_dict().items()}
    buf = io.BytesIO()
    if format == "npz":
        np.savez(buf, **torch_to_jax(sd, len(model.blocks), model.config.num_heads))
    elif format == "torch":
        torch.save(sd, buf)
    else:
        cfg = dataclasses.asdict(model.config)
        cfg["use_checkpointing"] = False
        payload = {"format": PROJECT_FORMAT, "version": 1, "config": cfg,
                   "state_dict": {k: v for k, v in sd.items() if k not in _BUFFERS}, "meta": dict(meta or {})}
        torch.save(payload, buf)
    atomic_write(path, buf.getvalue(), before_replace)
    return path


# file name -> format of the three exported copies of a trained model
EXPORT_FILES = {"teacher.pt": "bootstap", "teacher_ckpt.npz": "npz", "teacher_torch.pt": "torch"}
EXPORT_MARKER = "COMPLETE"
EXPORT_README = """\
teacher.pt        project format (config + weights + meta): model.checkpoint.load_checkpoint(path),
                  `bootstap track VIDEO --checkpoint teacher.pt`, `bootstap eval model.checkpoint=teacher.pt`,
                  `bootstap train model.checkpoint=teacher.pt`, `bootstap export teacher.pt OUT --format ...`
teacher_ckpt.npz  official JAX layout (tapnext_torch_utils.restore_model_from_jax_checkpoint); any of the
                  commands above read it too
teacher_torch.pt  official torch state dict (TAPNext(...).load_state_dict(sd, strict=True))
COMPLETE          written last: without it the export was interrupted and is incomplete
"""


def export_all(model: TAPNext, out_dir: str | os.PathLike, meta: Mapping[str, Any] | None = None,
               before_replace: BeforeReplace | None = None) -> Path:
    """Write `model` in the three formats (`EXPORT_FILES`) and a README into `out_dir`, then the
    `COMPLETE` marker (JSON: meta and file sizes). Each file is atomic; the marker is removed
    first and written last, so a folder with a marker holds one complete export."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / EXPORT_MARKER).unlink(missing_ok=True)
    for name, fmt in EXPORT_FILES.items():
        export_checkpoint(model, out_dir / name, fmt, meta if fmt == "bootstap" else None, before_replace)
    atomic_write(out_dir / "README.txt", EXPORT_README, before_replace)
    files = {name: (out_dir / name).stat().st_size for name in (*EXPORT_FILES, "README.txt")}
    marker = {"meta": dict(meta or {}), "bytes": files}
    atomic_write(out_dir / EXPORT_MARKER, (json.dumps(marker, indent=2, default=str) + "\n").encode(),
                       before_replace)
    return out_dir
