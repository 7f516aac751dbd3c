"""Training step time against torch's intra-op thread count, on the machine as it is and under extra load.

    python bench/threads_bench.py                       # table (markdown) on stdout
    python bench/threads_bench.py --loads 0 1 2 --steps 8 --json rows.json

For each extra load (that many busy-looping Python processes started by this script and stopped
after the row) and each thread setting (`trainer.threads=1`, `2`, and `0` = the default choice of
bootstap/runtime/threads.py), runs `bootstap train` (the embedded default: bundled small model,
built-in clips, batch 2) for `--steps` steps without evaluation, and reports the median and range
of the step times after the first two steps. OMP_NUM_THREADS is removed from the children's
environment so that the default is the project's own. The load average at the start of each run
and the default's choice (its start-up log line) are recorded too.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPIN = "while True: pass"


def run_train(threads: int, steps: int, work: Path) -> dict:
    run = work / f"run-{threads}-{time.time_ns()}"
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    load = os.getloadavg()[0]
    res = subprocess.run([sys.executable, "-m", "bootstap.cli", "train", f"trainer.steps={steps}", "eval=none",
                          "logging.tensorboard=false", f"trainer.checkpoint_every={steps}", f"trainer.threads={threads}",
                          f"hydra.run.dir={run}"], cwd=work, env=env, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(res.stderr[-2000:])
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    times = [r["step_time"] for r in rows if "step_time" in r][2:]
    chosen = re.search(r"threads: torch (\d+) intra-op[^\n]*", res.stdout + res.stderr)
    return {"threads": threads, "load_at_start": round(load, 2), "median_s": statistics.median(times),
            "min_s": min(times), "max_s": max(times), "n": len(times),
            "chosen": chosen.group(0) if chosen else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loads", type=int, nargs="+", default=[0, 2], help="extra busy-loop processes per block")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2, 0], help="trainer.threads values (0 = default)")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    out = []
    with tempfile.TemporaryDirectory() as d:
        for extra in args.loads:
            spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(extra)]
            try:
                if extra:
                    time.sleep(20)  # let the load average see them
                for t in args.threads:
                    row = run_train(t, args.steps, Path(d))
                    row["extra_load"] = extra
                    out.append(row)
                    print(json.dumps(row), file=sys.stderr, flush=True)
            finally:
                for p in spinners:
                    p.kill()
                    p.wait()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    print("| extra busy loops | trainer.threads | torch threads used | load avg at start | step s (median) | step s (min–max) |")
    print("|---|---|---|---|---|---|")
    for r in out:
        used = re.search(r"torch (\d+)", r["chosen"] or "")
        label = "0 (default)" if r["threads"] == 0 else str(r["threads"])
        print(f"| {r['extra_load']} | {label} | {used.group(1) if used else '?'} | {r['load_at_start']:.1f} | "
              f"{r['median_s']:.2f} | {r['min_s']:.2f}–{r['max_s']:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
