"""Peak-RSS measurements for bench/model_bench.py: one fresh process per (config, implementation,
mode, dtype), so no timing run's allocations inflate the numbers (method: model_bench's docstring).

    python bench/memory_bench.py --configs S-256 --memory-only [--checkpointing] --reference /path/to/tapnet

(`python bench/model_bench.py --memory-only ...` is the same.)
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import model_common as mb  # noqa: E402
from bench_report import _mem  # noqa: E402


def _proc_kib(key: str) -> int | None:
    with contextlib.suppress(OSError, AttributeError):
        return int(re.search(rf"{key}:\s+(\d+)", Path("/proc/self/status").read_text()).group(1))
    return None


def mem_worker(spec: dict) -> dict:
    """Runs in a fresh process: peak RSS of one train step / offline forward (see the module doc)."""
    import resource  # noqa: PLC0415

    torch.set_num_threads(spec["threads"])
    c = mb.CONFIGS[spec["config"]]
    ref = mb.load_reference(spec["reference"]) if spec["impl"] == "official" else None
    video, qp, tgt = mb.make_inputs(c)
    gc.collect()
    rss0 = _proc_kib("VmRSS")
    maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    sd = torch.load(spec["weights"], mmap=True, weights_only=True)
    if spec["impl"] == "ours":
        model = mb.build_ours(c, spec["checkpointing"])
        model.load_state_dict(sd, strict=True)
    else:
        model = mb.build_official(ref, c, spec["checkpointing"], sd)
    del sd
    gc.collect()
    rss1 = _proc_kib("VmRSS")
    reset = False
    with contextlib.suppress(OSError):
        Path("/proc/self/clear_refs").write_text("5")
        reset = True
    runner = mb.Runner(spec["impl"], model, (c["image"] / 256, c["image"] / 256), (256, 256), spec["bf16"])
    if spec["mode"] == "train":
        runner.train_step(video, qp, tgt)
    else:
        runner.offline(video, qp)
    hwm = _proc_kib("VmHWM") if reset else None
    if hwm is None or rss0 is None:  # fallback: ru_maxrss (kB on Linux), not resettable -> upper bound
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return {"peak_mib": (peak - maxrss0) / 1024, "step_mib": None, "weights_mib": None, "method": "ru_maxrss"}
    return {"peak_mib": (hwm - rss0) / 1024, "step_mib": (hwm - rss1) / 1024, "weights_mib": (rss1 - rss0) / 1024,
            "method": "VmHWM after clear_refs - VmRSS before build"}


def measure_memory(spec: dict) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--_mem-worker", json.dumps(spec)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode:
        return {"error": (p.stderr or p.stdout).strip().splitlines()[-1] if (p.stderr or p.stdout) else f"rc {p.returncode}"}
    return json.loads(p.stdout.strip().splitlines()[-1])


def memory_only(args) -> int:
    """Peak-RSS rows only, with no timing in this process: at S-256 the timed runs leave the parent
    holding many GiB, which starves the fresh worker processes."""
    names = [n.strip() for n in args.configs.split(",") if n.strip()]
    impls = ["ours"] + (["official"] if args.reference else [])
    out = {}
    print("| config | dtype | checkpointing | mode | " + " | ".join(f"{k} peak MiB" for k in impls)
          + (" | ours/official |" if args.reference else " |"))
    print("|---" * (4 + len(impls) + bool(args.reference)) + "|")
    for name in names:
        if name not in mb.CONFIGS:
            raise SystemExit(f"unknown config {name!r}; choose from {list(mb.CONFIGS)}")
        with tempfile.NamedTemporaryFile(suffix=".pt") as f:
            torch.save(mb.build_ours(mb.CONFIGS[name], False).state_dict(), f.name)
            for bf16 in ([False, True] if args.bf16 else [False]):
                for mode in ("train", "offline"):
                    got = {k: measure_memory({"config": name, "impl": k, "mode": mode, "bf16": bf16,
                                              "threads": args.threads, "checkpointing": args.checkpointing,
                                              "weights": f.name, "reference": args.reference}) for k in impls}
                    out[f"{name}/{'bf16' if bf16 else 'fp32'}/{mode}"] = got
                    cells = [_mem({"mem_x": got[k]}, "x") for k in impls]
                    ratio = ""
                    if args.reference and all("peak_mib" in got[k] for k in impls):
                        ratio = f" {got['ours']['peak_mib'] / got['official']['peak_mib']:.2f}x |"
                    print(f"| {name} | {'bf16' if bf16 else 'fp32'} | {args.checkpointing} | {mode} | "
                          + " | ".join(cells) + " |" + ratio, flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mb.add_args(ap)
    ap.add_argument("--_mem-worker", dest="_mem_worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._mem_worker:
        print(json.dumps(mem_worker(json.loads(args._mem_worker))))
        return 0
    return memory_only(args)


if __name__ == "__main__":
    raise SystemExit(main())
