"""Training-step speed: eager against torch.compile, fp32 against bf16 autocast, with the official module beside.

One process, one config at a time; every variant is timed in alternation (`alternate`), so the machine's
drift hits them alike, and the ratios in a row come from the same minutes. A step is what `model_bench`'s
`train` row is: forward with the per-layer heads, the tracking loss, backward (ours); the official port
runs its own forward (final heads only) under our loss. Compile time is the first compiled step's wall time
(inductor's on-disk cache makes a second run's first step shorter: clear /tmp/torchinductor_$USER for cold
figures). `compiled` uses `model.ops.compiling`'s options, `compiled-defaults` inductor's defaults.

    python bench/train_bench.py --configs tiny-b4 --reps 5 --threads 2 --reference /tmp/tapnet_ref
    python bench/train_bench.py --configs S-256 --reps 2 --variants eager,compiled --json out.json

`tiny-b4` is the bundled model's size with the finetune's batch (4 clips of 16 frames, 32 queries);
GFLOP/s use `costs.train_flops`, their share is of the matmul ceiling measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from costs import machine_info, measure_ceilings, train_flops  # noqa: E402
from model_common import CONFIGS, Runner, build_official, build_ours, load_reference, make_inputs  # noqa: E402

from model.ops.compiling import compile_module  # noqa: E402

TRAIN_CONFIGS = {
    "tiny-b4": dict(CONFIGS["tiny"], lru=256, B=4),  # model/weights/ego-small.pt's size, the finetune's batch
    "tiny": dict(CONFIGS["tiny"], lru=256, B=1),
    "S-256": dict(CONFIGS["S-256"], B=1),
}
VARIANTS = ("eager", "eager-bf16", "compiled", "compiled-bf16", "compiled-defaults", "official")


def batched(c: dict, seed: int = 0):
    import dataclasses

    video, qp, tgt = make_inputs(c, seed)
    b = c["B"]
    rep = lambda x: x.expand(b, *x.shape[1:]).contiguous()  # noqa: E731
    return rep(video), rep(qp), type(tgt)(**{f.name: rep(getattr(tgt, f.name)) for f in dataclasses.fields(tgt)})


def build_variant(name: str, c: dict, ref, sd):
    bf16 = name.endswith("bf16")
    if name == "official":
        model = build_official(ref, c, False, sd)
        impl = "official"
    else:
        model = build_ours(c, False)
        model.load_state_dict(sd)
        impl = "ours"
        if name == "compiled-defaults":  # inductor's own defaults: what trainer.compile did before
            model = torch.compile(model)
        elif name.startswith("compiled"):
            model = compile_module(model, torch.device("cpu"))
    s = c["image"]
    return Runner(impl, model, (s / 256, s / 256), (256, 256), bf16)


def bench(name: str, args, ref, ceilings: dict) -> dict:
    c = TRAIN_CONFIGS[name]
    video, qp, tgt = batched(c)
    sd = build_ours(c, False).state_dict()
    runners, compile_s = {}, {}
    for v in args.variants:
        if v == "official" and ref is None:
            continue
        r = build_variant(v, c, ref, sd)
        t0 = time.perf_counter()
        r.train_step(video, qp, tgt, v != "official")  # warm-up: the compile for compiled variants
        compile_s[v] = time.perf_counter() - t0
        runners[v] = r
    times = {v: [] for v in runners}
    for _ in range(args.reps):
        for v, r in runners.items():
            times[v].append(r.train_step(video, qp, tgt, v != "official"))
    row = {"config": name, "shape": c, "threads": torch.get_num_threads(), "variants": {}}
    base = statistics.median(times["eager"]) if "eager" in times else None
    for v, ts in times.items():
        med = statistics.median(ts)
        flops = train_flops(c, c["T"], v != "official", False) * c["B"]
        ceiling = ceilings["bf16_gflops" if v.endswith("bf16") else "fp32_gflops"]
        row["variants"][v] = {"step_s": med, "steps_per_s": 1 / med, "first_step_s": compile_s[v],
                              "vs_eager": (base / med) if base else None, "gflops": flops / med / 1e9,
                              "ceiling_share": flops / med / 1e9 / ceiling, "raw": ts}
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", default="tiny-b4", help=f"comma list of {', '.join(TRAIN_CONFIGS)}")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma list of {', '.join(VARIANTS)}")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--reference", metavar="PATH", help="tapnet checkout root (the official module)")
    ap.add_argument("--json", metavar="PATH")
    args = ap.parse_args(argv)
    args.variants = [v for v in args.variants.split(",") if v]
    unknown = [v for v in args.variants if v not in VARIANTS] + [c for c in args.configs.split(",") if c not in TRAIN_CONFIGS]
    if unknown:
        ap.error(f"unknown {unknown}")
    torch.set_num_threads(args.threads)
    ref = load_reference(args.reference) if args.reference else None
    ceilings = measure_ceilings()
    print(f"machine: {machine_info()}; {args.threads} thread(s); ceilings fp32 {ceilings['fp32_gflops']:.0f}, "
          f"bf16 {ceilings['bf16_gflops']:.0f} GFLOP/s")
    rows = [bench(name, args, ref, ceilings) for name in args.configs.split(",")]
    print("| config | variant | step s | steps/s | × eager fp32 | first step s | GFLOP/s | share of ceiling |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        for v, r in row["variants"].items():
            ratio = f"{r['vs_eager']:.2f}" if r["vs_eager"] else "–"
            print(f"| {row['config']} | {v} | {r['step_s']:.3f} | {r['steps_per_s']:.2f} | {ratio} | "
                  f"{r['first_step_s']:.1f} | {r['gflops']:.1f} | {100 * r['ceiling_share']:.1f} % |")
    if args.json:
        Path(args.json).write_text(json.dumps({"ceilings": ceilings, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
