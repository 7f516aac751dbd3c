"""TAPNext speed, memory and FLOP efficiency: bootstap's `model.TAPNext` against the official torch port.

    python bench/model_bench.py                                   # all configs, ours only, float32
    python bench/model_bench.py --configs tiny --reps 1 --reference /path/to/tapnet
    python bench/model_bench.py --bf16 --threads 2 --json out.json
    python bench/model_bench.py --profile tiny                    # top-20 ops of ours' train step

`--reference PATH` is a tapnet checkout root (PATH/tapnet/tapnext/tapnext_torch.py). The official
module is built at the same configuration and loads ours' state_dict with strict=True, so both run
the same weights on the same inputs in the same process. Before timing, ours' offline (eval) outputs
are asserted equal to the official's within 1e-3 (float32): tracks, track logits, visibility logits.

Timing: every measurement alternates the implementations (ours, official, ours, official, ...) for
`--reps` repetitions after one warm-up each and reports the median, so the machine's drift between
runs cancels in the ratios. Batch 1, float32 unless `--bf16` (adds bf16-autocast rows).

  train     forward + backward of the tracking loss (`bootstap.train.losses.tracking_loss`,
            `supervised_targets`, `LossWeights()`, random targets). Ours: per-layer loss over
            `return_intermediates=True` (depth + 1 prediction sets). Official: the same loss on its
            final outputs only (it has no per-layer outputs); in .train() mode it runs its pscan,
            whose gradients are wrong (they divide by the running product of `a`) - it is timed
            as shipped. Official tracks are in bins; they are scaled by image_size / 256 before the
            loss (the same units as ours).
  offline   eval, no_grad, all T frames in one call.
  online    eval, no_grad, first call frame 0 with all queries, then frame by frame with the
            state; ms/frame is the median over frames 1..T-1 (then the median over reps).
  memory    peak RSS in a fresh subprocess per (config, implementation, mode, dtype): VmRSS is read
            before the model is built; the weights are built and loaded (from an mmap'd file, so the
            loading copy leaves RSS), the kernel's peak-RSS counter is reset
            (`echo 5 > /proc/self/clear_refs`), one train step (or offline forward) runs, and VmHWM
            is read. Reported: VmHWM - VmRSS(before build), i.e. weights (+ grads) + activations +
            workspace. The step-only growth (VmHWM - VmRSS after loading) is in the JSON. Without
            clear_refs it falls back to ru_maxrss (an upper bound; flagged in the JSON). The workers
            and `--memory-only` live in bench/memory_bench.py.

FLOPs are counted analytically (`forward_flops`); GFLOP/s = FLOPs / median time, and its fraction of
the fp32 (or bf16) matmul ceiling measured in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout, installed or not


sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_report import FOOTNOTES, format_ceilings, format_table  # noqa: E402,F401  (FOOTNOTES: bench/run.py)
from costs import PATCH, forward_flops, machine_info, measure_ceilings, train_flops  # noqa: E402,F401
from model_common import (ATOL, CONFIGS, MIB, Runner, add_args, build_official, build_ours, load_reference,  # noqa: E402,F401
                          make_inputs, model_kwargs)
import memory_bench  # noqa: E402

def max_diffs(a, b) -> dict[str, float]:
    return {k: float((x.float() - y.float()).abs().max()) for k, x, y in zip(("tracks", "track_logits", "visible_logits"), a, b)}


def alternate(fns: dict[str, callable], reps: int) -> dict[str, list[float]]:
    """One warm-up each, then reps rounds of fn() in order; returns the raw seconds per name."""
    for fn in fns.values():
        fn()
    out: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, fn in fns.items():
            out[k].append(fn())
    return out


# ------------------------------------------------------------------------------------------- bench
def bench_config(name: str, args, ref, ceilings: dict, log=print) -> dict:
    c = CONFIGS[name]
    ours_model = build_ours(c, args.checkpointing)
    sd = ours_model.state_dict()
    bin_size, num_bins = ours_model.bin_size, ours_model.num_bins
    video, qp, tgt = make_inputs(c)
    models = {"ours": ours_model}
    if ref is not None:
        models["official"] = build_official(ref, c, args.checkpointing, sd)
    result = {"config": name, **c, "checkpointing": args.checkpointing, "rows": [], "ratios": [], "checks": {}}
    compiled = torch.compile(ours_model) if args.compile else None

    # correctness guard (float32, eval): ours' offline outputs == official's
    if ref is not None:
        fp = {k: Runner(k, m, bin_size, num_bins, False) for k, m in models.items()}
        d = max_diffs(fp["ours"].offline(video, qp)[1], fp["official"].offline(video, qp)[1])
        result["checks"]["offline_fp32_max_abs_diff"] = d
        bad = {k: v for k, v in d.items() if not v <= ATOL}
        if bad:  # not `assert`: the guard must survive python -O
            raise AssertionError(f"{name}: ours' offline outputs differ from the official's by more than {ATOL}: {bad}")

    weights_file = None
    if not args.no_memory:
        weights_file = tempfile.NamedTemporaryFile(suffix=".pt", delete=False)
        torch.save(sd, weights_file.name)
    try:
        for bf16 in ([False, True] if args.bf16 else [False]):
            dtype = "bf16" if bf16 else "fp32"
            runners = {k: Runner(k, m, bin_size, num_bins, bf16) for k, m in models.items()}
            log(f"  {name} {dtype}: train ...", flush=True)
            fns = {k: (lambda r=r: r.train_step(video, qp, tgt)) for k, r in runners.items()}
            if ref is not None:  # ours with the official's loss (final set only): the like-for-like train time
                fns = {"ours": fns["ours"], "ours_final": lambda r=runners["ours"]: r.train_step(video, qp, tgt, False),
                       "official": fns["official"]}
            tr = alternate(fns, args.reps)
            for m in models.values():
                m.zero_grad(set_to_none=True)
            log(f"  {name} {dtype}: offline ...", flush=True)
            off = alternate({k: (lambda r=r: r.offline(video, qp)[0]) for k, r in runners.items()}, args.reps)
            log(f"  {name} {dtype}: online ...", flush=True)
            online_out = {}

            def online(k, r):
                s, out = r.online(video, qp)
                online_out[k] = out
                return s

            onl_fns = {k: (lambda k=k, r=r: online(k, r)) for k, r in runners.items()}
            if args.compile:  # ours' per-frame step through torch.compile (warm-up pass compiles it)
                rc = Runner("ours", compiled, bin_size, num_bins, bf16)
                onl_fns["ours_compiled"] = lambda rc=rc: online("ours_compiled", rc)
            onl = alternate(onl_fns, args.reps)
            if args.compile:
                d = max_diffs(online_out["ours_compiled"], online_out["ours"])
                result["checks"][f"online_compiled_{dtype}_max_abs_diff"] = d
                if not bf16 and not d["tracks"] <= ATOL:  # bf16: informational (flat random logits, see RESULTS)
                    raise AssertionError(f"{name}: compiled online tracks differ from eager by {d['tracks']}")
            if ref is not None:
                result["checks"][f"online_{dtype}_max_abs_diff"] = max_diffs(online_out["ours"], online_out["official"])
            ceil = ceilings["bf16_gflops" if bf16 else "fp32_gflops"]
            for k in runners:
                row = {"impl": k, "dtype": dtype,
                       "train_s": statistics.median(tr[k]), "offline_s": statistics.median(off[k]),
                       "online_s_per_frame": statistics.median(onl[k]),
                       "raw": {"train_s": tr[k], "offline_s": off[k], "online_s_per_frame": onl[k]},
                       "flops": {"train": train_flops(c, c["T"], k == "ours", args.checkpointing),
                                 "offline": forward_flops(c, c["T"]), "online_per_frame": forward_flops(c, 1)}}
                row["gflops"] = {"train": row["flops"]["train"] / row["train_s"] / 1e9,
                                 "offline": row["flops"]["offline"] / row["offline_s"] / 1e9,
                                 "online": row["flops"]["online_per_frame"] / row["online_s_per_frame"] / 1e9}
                if k == "ours" and "ours_compiled" in onl:
                    row["online_compiled_s_per_frame"] = statistics.median(onl["ours_compiled"])
                    row["raw"]["online_compiled_s_per_frame"] = onl["ours_compiled"]
                    row["gflops"]["online_compiled"] = row["flops"]["online_per_frame"] / row["online_compiled_s_per_frame"] / 1e9
                if k == "ours" and "ours_final" in tr:
                    row["train_final_s"] = statistics.median(tr["ours_final"])
                    row["raw"]["train_final_s"] = tr["ours_final"]
                    row["flops"]["train_final"] = train_flops(c, c["T"], False, args.checkpointing)
                    row["gflops"]["train_final"] = row["flops"]["train_final"] / row["train_final_s"] / 1e9
                row["ceiling_fraction"] = {m: v / ceil for m, v in row["gflops"].items()}
                if weights_file is not None:
                    log(f"  {name} {dtype}: memory ({k}) ...", flush=True)
                    for mode in ("train", "offline"):
                        row[f"mem_{mode}"] = memory_bench.measure_memory(
                            {"config": name, "impl": k, "mode": mode, "bf16": bf16, "threads": args.threads,
                             "checkpointing": args.checkpointing, "weights": weights_file.name,
                             "reference": args.reference})
                result["rows"].append(row)
            if ref is not None:
                o, f = (next(r for r in result["rows"] if r["impl"] == k and r["dtype"] == dtype)
                        for k in ("ours", "official"))
                ratio = {"dtype": dtype, **{m: f[m] / o[m] for m in ("train_s", "offline_s", "online_s_per_frame")},
                         "train_final_s": f["train_s"] / o["train_final_s"]}
                if "online_compiled_s_per_frame" in o:
                    ratio["online_compiled"] = f["online_s_per_frame"] / o["online_compiled_s_per_frame"]
                for mode in ("train", "offline"):
                    mo, mf = o.get(f"mem_{mode}", {}), f.get(f"mem_{mode}", {})
                    if "peak_mib" in mo and "peak_mib" in mf and mf["peak_mib"] > 0:
                        ratio[f"mem_{mode}"] = mo["peak_mib"] / mf["peak_mib"]
                result["ratios"].append(ratio)
    finally:
        if weights_file is not None:
            weights_file.close()
            os.unlink(weights_file.name)
    return result


# ------------------------------------------------------------------------------------------- report
def run_bench(args, log=print) -> dict:
    torch.set_num_threads(args.threads)
    ref = load_reference(args.reference) if args.reference else None
    names = [n.strip() for n in args.configs.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        raise SystemExit(f"unknown config(s) {unknown}; choose from {list(CONFIGS)}")
    res = {"machine": machine_info(), "args": {k: v for k, v in vars(args).items() if not k.startswith("_")}}
    log("measuring ceilings ...", flush=True)
    res["ceilings"] = {**measure_ceilings(args.ceiling_n, args.ceiling_reps), "threads": torch.get_num_threads()}
    res["configs"] = []
    for n in names:
        log(f"config {n} ...", flush=True)
        res["configs"].append(bench_config(n, args, ref, res["ceilings"], log=log))
    return res


def profile(name: str, args) -> str:
    """Top-20 ops (self CPU time) of ours' train step after one warm-up step."""
    from torch.profiler import ProfilerActivity, profile as tprofile  # noqa: PLC0415

    torch.set_num_threads(args.threads)
    c = CONFIGS[name]
    m = build_ours(c, args.checkpointing)
    video, qp, tgt = make_inputs(c)
    r = Runner("ours", m, m.bin_size, m.num_bins, args.bf16)
    r.train_step(video, qp, tgt)
    with tprofile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(max(1, args.reps)):
            r.train_step(video, qp, tgt)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_args(ap)
    ap.add_argument("--profile", metavar="CONFIG", help="print the top-20 ops of ours' train step and exit")
    args = ap.parse_args(argv)
    if args.memory_only:
        return memory_bench.memory_only(args)
    if args.profile:
        if args.profile not in CONFIGS:
            raise SystemExit(f"unknown config {args.profile!r}; choose from {list(CONFIGS)}")
        print(f"ours' train step, {args.profile}, {args.threads} thread(s), {'bf16' if args.bf16 else 'fp32'}, "
              f"{max(1, args.reps)} step(s) profiled after one warm-up")
        print(profile(args.profile, args))
        return 0
    res = run_bench(args, log=lambda *a, **k: print(*a, file=sys.stderr, **k))
    m = res["machine"]
    print(f"{m['date']}  {m['cpu']}, nproc {m['nproc']}, torch {m['torch']}, {res['ceilings']['threads']} thread(s), "
          f"loadavg at start {m['loadavg_at_start']}")
    print(format_ceilings(res["ceilings"]))
    print(format_table(res))
    print(FOOTNOTES)
    for cr in res["configs"]:
        for k, v in cr["checks"].items():
            note = " (informational: bf16 rounding can flip a soft-argmax window)" if "bf16" in k else ""
            print(f"check {cr['config']} {k}{note}: " + ", ".join(f"{a} {b:.2e}" for a, b in v.items()))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
