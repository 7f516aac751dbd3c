"""The one-command benchmark: matmul/copy ceilings, TAPNext model rows, augmentation and data throughput.

    python bench/run.py --reference /path/to/tapnet --json bench.json     # full (tiny, small, S-256)
    python bench/run.py --quick                                          # tiny only, 1 rep, short data/augment runs

Model rows come from `bench/model_bench.py` (imported; see its docstring for the method: alternating
ours/official repetitions, medians, peak RSS in fresh subprocesses, analytic FLOPs). The augmentation
(`bench/augment_bench.py`) and data-source (`bench/data_bench.py`) summaries run as subprocesses with
their JSON output when those scripts are present; a failing part is reported as a row, not fatal.
Everything is printed as one table (area | item | result); `--json PATH` writes all numbers.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import model_bench as mb  # noqa: E402


def _sub_json(cmd: list[str], timeout: float, lines: bool) -> tuple[object | None, str | None]:
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=HERE.parent)
    except subprocess.TimeoutExpired:
        return None, f"timed out after {timeout:.0f} s"
    if p.returncode:
        tail = (p.stderr or p.stdout).strip().splitlines()
        return None, tail[-1] if tail else f"exit status {p.returncode}"
    try:
        if lines:
            return [json.loads(ln) for ln in p.stdout.splitlines() if ln.strip().startswith("{")], None
        return json.loads(p.stdout[p.stdout.index("{"):]), None
    except (ValueError, json.JSONDecodeError) as e:
        return None, f"unparsable output: {e}"


def augment_summary(quick: bool, timeout: float) -> tuple[object | None, str | None]:
    script = HERE / "augment_bench.py"
    if not script.is_file():
        return None, "bench/augment_bench.py not found"
    return _sub_json([sys.executable, str(script), "--clips", "1" if quick else "5", "--json"], timeout, lines=False)


def data_summary(quick: bool, timeout: float) -> tuple[object | None, str | None]:
    script = HERE / "data_bench.py"
    if not script.is_file():
        return None, "bench/data_bench.py not found"
    args = ["--seconds", "0.5", "--min-clips", "1"] if quick else []
    return _sub_json([sys.executable, str(script), "--json", *args], timeout, lines=True)


def _ms(s):
    return f"{1e3 * s:.1f} ms" if s is not None else "-"


def combined_rows(out: dict) -> list[tuple[str, str, str]]:
    rows: list[tuple[str, str, str]] = []
    m = out["model"]
    c = m["ceilings"]
    th = c["threads"]
    rows += [("ceiling", f"fp32 matmul {c['matmul_n']}^3, {th} thread(s)", f"{c['fp32_gflops']:.1f} GFLOP/s"),
             ("ceiling", f"bf16 matmul {c['matmul_n']}^3, {th} thread(s)", f"{c['bf16_gflops']:.1f} GFLOP/s"),
             ("ceiling", f"copy (clone {c['copy_mib']} MiB, read+write)", f"{c['copy_gbps']:.1f} GB/s")]
    for cr in m["configs"]:
        area = (f"model {cr['config']} ({cr['image']}px {cr['width']}/{cr['depth']}/{cr['heads']}/{cr['lru']}, "
                f"T{cr['T']} Q{cr['Q']})")
        for r in cr["rows"]:
            parts = [f"train {_ms(r['train_s'])} ({r['gflops']['train']:.1f} GF/s, "
                     f"{100 * r['ceiling_fraction']['train']:.0f}%)"]
            if "train_final_s" in r:
                parts.append(f"train final-loss {_ms(r['train_final_s'])}")
            parts += [f"offline {_ms(r['offline_s'])} ({r['gflops']['offline']:.1f} GF/s, "
                      f"{100 * r['ceiling_fraction']['offline']:.0f}%)",
                      f"online {1e3 * r['online_s_per_frame']:.1f} ms/frame ({r['gflops']['online']:.1f} GF/s)"]
            for mode in ("train", "offline"):
                mm = r.get(f"mem_{mode}")
                if mm:
                    parts.append(f"peak {mode} " + ("error" if "error" in mm else f"{mm['peak_mib']:.0f} MiB"))
            rows.append((area, f"{r['impl']} {r['dtype']}", " · ".join(parts)))
        for q in cr["ratios"]:
            parts = [f"train {q['train_s']:.2f}x", f"train final-loss {q['train_final_s']:.2f}x",
                     f"offline {q['offline_s']:.2f}x", f"online {q['online_s_per_frame']:.2f}x"]
            parts += [f"mem {mode} {q[f'mem_{mode}']:.2f}x (ours/official)" for mode in ("train", "offline")
                      if f"mem_{mode}" in q]
            rows.append((area, f"official/ours {q['dtype']}", " · ".join(parts)))
        for k, v in cr["checks"].items():
            note = " (informational)" if "bf16" in k else ""
            rows.append((area, f"check {k}{note}", ", ".join(f"{a} {b:.1e}" for a, b in v.items())))
    aug = out.get("augment")
    if isinstance(aug, dict) and "results" in aug:
        for r in aug["results"]:
            rows.append(("augment 480x854->256 T48", r["path"],
                         f"warp {r['warp_fps']:.0f} · jpeg {r['jpeg_fps']:.0f} · warp+jpeg {r['warp_jpeg_fps']:.0f} frames/s"))
    elif out.get("augment_error"):
        rows.append(("augment", "skipped", out["augment_error"]))
    data = out.get("data")
    if isinstance(data, list):
        for r in data:
            if "error" in r:
                rows.append(("data (1 worker)", r["source"], f"error: {r['error']}"))
            else:
                rows.append(("data (1 worker)", r["source"],
                             f"{r['clips_per_s']:.2f} clips/s · {r['frames_per_s']:.0f} frames/s · "
                             f"{r['ms_per_clip']:.1f} ms/clip · {r['shape']}"))
    elif out.get("data_error"):
        rows.append(("data", "skipped", out["data_error"]))
    return rows


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mb.add_args(ap)
    ap.add_argument("--quick", action="store_true", help="tiny only, 1 rep (unless --reps), short augment/data runs")
    ap.add_argument("--skip-augment", action="store_true")
    ap.add_argument("--skip-data", action="store_true")
    ap.add_argument("--part-timeout", type=float, default=1800.0, help="seconds per augment/data subprocess")
    args = ap.parse_args(argv)
    if args.quick:
        args.configs = "tiny"
        if not any(a == "--reps" or a.startswith("--reps=") for a in argv):
            args.reps = 1
    json_path, args.json = args.json, None

    def log(*a, **k):
        print(*a, file=sys.stderr, **k)

    out: dict = {"model": mb.run_bench(args, log=log)}
    if not args.skip_augment:
        log("augment_bench ...", flush=True)
        out["augment"], err = augment_summary(args.quick, args.part_timeout)
        if err:
            out["augment_error"] = err
    if not args.skip_data:
        log("data_bench ...", flush=True)
        out["data"], err = data_summary(args.quick, args.part_timeout)
        if err:
            out["data_error"] = err

    m = out["model"]["machine"]
    print(f"{m['date']}  {m['cpu']}, nproc {m['nproc']}, torch {m['torch']}, python {m['python']}, "
          f"loadavg at start {tuple(round(x, 2) for x in m['loadavg_at_start'] or ())}")
    print("| area | item | result |\n|---|---|---|")
    for area, item, result in combined_rows(out):
        print(f"| {area} | {item} | {result} |")
    print(mb.FOOTNOTES)
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=2))
        print(f"wrote {json_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
