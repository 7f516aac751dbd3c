"""Soak run: a long `bootstap train` on live data, sampled for leaks (issue 24 §6).

What runs, all in a fresh work folder (default `outputs/soak/<time>/`):

* `rec/`: a folder of MCAP robot logs (one camera topic, 48x64 RGB frames at 10 fps) that this script
  writes itself, one at start and a new one every ``--add-every`` seconds (written beside the folder,
  then renamed in, as a recorder that closes its file would);
* `bootstap ingest --watch rec --out shards` turning each new log into tar shards and bumping the
  manifest's version;
* `bootstap train experiment=debug` on those shards with ``data.num_workers`` worker processes and
  ``data.refresh_every``, so the run picks the new shards up while it goes; its ``TMPDIR`` is `tmp/`.

Every ``--sample-every`` seconds the script reads /proc for the trainer and all its descendants (the
DataLoader workers): resident memory (VmRSS summed, and PSS summed, which counts the pages the forked
workers share with the trainer once), open file descriptors, threads, and the disk used by `tmp/` and
by the run folder (checkpoints are pruned to ``trainer.keep_last``, so it should stay flat). The watcher's
RSS and the manifest version are sampled beside them. The run ends at ``--steps`` or after ``--minutes``
(then a SIGTERM to the trainer, which saves and exits), whichever comes first.

Growth is judged on the second half of the samples (the first half holds the warm-up: imports, the first
epoch, the page cache): an RSS slope (least squares; trainer tree and watcher) above ``--max-rss-slope``
MiB/h, a disk slope (tmp dir, run dir without `metrics.jsonl`) above ``--max-disk-slope`` MiB/h, and fds or
threads that rise at every sample of the second half (or end above where they started by more than
``--max-count-rise``) are flagged. PSS and `metrics.jsonl` (which grows by design) are shown, not judged.
Writes `samples.csv`, `summary.json` and `table.md` (the markdown that `docs/reliability.md` "Soak run"
shows) into the work folder; the exit code is 1 when the trainer failed or something grew.

    nice -n 10 python bench/soak.py --steps 100000 --minutes 35 --workdir outputs/soak/main   # docs/reliability.md
    python bench/soak.py --steps 600 --minutes 2 --sample-every 10 --add-every 30             # a 2-minute trial
    python bench/soak.py --render outputs/soak/main/summary.json                              # the table again
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the MCAP writers of the test fixtures (official mcap libraries)

import numpy as np  # noqa: E402
from media_files import NS, T0, write_ros2, raw_fields  # noqa: E402

FIELDS = ("minute", "step", "manifest_version", "shards", "procs", "rss_mib", "pss_mib", "fds", "threads",
          "tmp_mib", "run_mib", "metrics_kib", "watcher_rss_mib")


def write_log(path: Path, index: int, frames: int, h: int = 48, w: int = 64) -> None:
    """One MCAP log of a textured scene panning past the camera: log `index` starts elsewhere in the scene,
    so every log is new footage. Written to a side file first, then renamed into place."""
    rng = np.random.default_rng(index)
    scene = (rng.random((h * 2, w * 4, 3)) * 255).astype(np.uint8)
    scene = np.ascontiguousarray(np.kron(scene[::4, ::4], np.ones((4, 4, 1), np.uint8)))  # blocks: trackable
    msgs = []
    for i in range(frames):
        x = (3 * i + 17 * index) % (scene.shape[1] - w)
        y = (i // 2) % (scene.shape[0] - h)
        t = T0 + index * 1000 * NS + i * NS // 10
        msgs.append(("raw", raw_fields(np.ascontiguousarray(scene[y:y + h, x:x + w]), "rgb8"), t, t))
    side = path.parent.parent / f".{path.name}.part"
    write_ros2(side, {"/camera/front/image_raw": msgs})
    os.replace(side, path)


def descendants(pid: int) -> list[int]:
    """`pid` and every process below it (from /proc/*/stat parent ids)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def _status(pid: int) -> dict[str, int]:
    values = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmRSS", "Threads"):
            values[key] = int(rest.split()[0])
    return values


def _pss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1])
    return 0


def process_tree(pid: int) -> dict[str, float]:
    """RSS / PSS (MiB), fds and threads summed over `pid` and its descendants; a process that exits
    between the listing and the read is left out of that sample."""
    tot = {"procs": 0, "rss_mib": 0.0, "pss_mib": 0.0, "fds": 0, "threads": 0}
    for p in descendants(pid):
        try:
            st = _status(p)
            pss = _pss_kib(p)
            fds = len(os.listdir(f"/proc/{p}/fd"))
        except (OSError, ValueError):
            continue
        tot["procs"] += 1
        tot["rss_mib"] += st.get("VmRSS", 0) / 1024
        tot["pss_mib"] += pss / 1024
        tot["fds"] += fds
        tot["threads"] += st.get("Threads", 0)
    return tot


def du_mib(folder: Path, skip: tuple[str, ...] = ()) -> float:
    total = 0
    for dirpath, _, files in os.walk(folder):
        for name in files:
            if name in skip:
                continue
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:  # removed while walking (a pruned checkpoint)
                pass
    return total / 2**20


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def last_step(metrics: Path) -> int:
    try:
        lines = metrics.read_text().splitlines()
    except OSError:
        return 0
    for line in reversed(lines):
        row = json.loads(line)
        if "loss" in row:
            return int(row["step"])
    return 0


def manifest_state(shards: Path) -> tuple[int, int]:
    try:
        m = json.loads((shards / "manifest.json").read_text())
    except (OSError, ValueError):
        return 0, 0
    return int(m.get("version", 0)), len(m.get("shards", []))


def slope_per_hour(xs_min: list[float], ys: list[float]) -> float:
    if len(xs_min) < 2 or max(xs_min) == min(xs_min):
        return 0.0
    return float(np.polyfit(np.asarray(xs_min) / 60.0, np.asarray(ys, float), 1)[0])


def judge(samples: list[dict], max_rss_slope: float, max_disk_slope: float, max_count_rise: int) -> dict:
    """Per quantity: its first / last value and slope over the second half, and whether that is growth."""
    half = samples[len(samples) // 2:]
    xs = [s["minute"] for s in half]
    out = {}
    # PSS moves by ~100 MiB as pages are shared and unshared between the trainer and its forked workers, and
    # metrics.jsonl grows by design (one row per logged step): both are shown, neither is judged
    for key, limit in (("rss_mib", max_rss_slope), ("pss_mib", None), ("tmp_mib", max_disk_slope),
                       ("run_mib", max_disk_slope), ("metrics_kib", None), ("watcher_rss_mib", max_rss_slope)):
        slope = slope_per_hour(xs, [s[key] for s in half])
        out[key] = {"first": half[0][key], "last": half[-1][key], "slope_per_h": round(slope, 2),
                    "growth": bool(limit is not None and len(half) >= 3 and slope > limit)}
    for key in ("fds", "threads"):
        vals = [s[key] for s in half]
        rising = len(vals) >= 3 and all(b > a for a, b in zip(vals, vals[1:]))
        out[key] = {"first": vals[0], "last": vals[-1], "slope_per_h": round(slope_per_hour(xs, vals), 2),
                    "growth": bool(rising or vals[-1] - vals[0] > max_count_rise)}
    return out


def table(samples: list[dict], verdict: dict, info: dict) -> str:
    lines = ["| minute | step | manifest version | shards | processes | RSS MiB | PSS MiB | fds | threads "
             "| tmp MiB | run dir MiB | metrics.jsonl KiB | watcher RSS MiB |", "|" + "---|" * len(FIELDS)]
    for s in samples:
        lines.append("| " + " | ".join(f"{s[k]:.1f}" if isinstance(s[k], float) else str(s[k]) for k in FIELDS) + " |")
    names = {"rss_mib": "RSS (MiB)", "pss_mib": "PSS (MiB)", "fds": "open fds", "threads": "threads",
             "tmp_mib": "tmp dir (MiB)", "run_mib": "run dir without metrics.jsonl (MiB)",
             "metrics_kib": "metrics.jsonl (KiB)", "watcher_rss_mib": "watcher RSS (MiB)"}
    lines += ["", "Second half of the run (from minute %.1f):" % samples[len(samples) // 2]["minute"], "",
              "| quantity | first | last | slope per hour | growth? |", "|---|---|---|---|---|"]
    for key, name in names.items():
        v = verdict[key]
        first, last = (f"{v[k]:.1f}" if isinstance(v[k], float) else v[k] for k in ("first", "last"))
        said = "**GROWTH**" if v["growth"] else "not judged" if key in ("pss_mib", "metrics_kib") else "no"
        lines.append(f"| {name} | {first} | {last} | {v['slope_per_h']:+.1f} | {said} |")
    lines += ["", f"Ended: {info['ended']} at step {info['step']} after {info['minutes']:.1f} min; "
              f"{info['logs_added']} logs added while training, manifest version {info['manifest_version']}; "
              f"train exit code {info['train_rc']}, watcher exit code {info['watch_rc']}; "
              f"{info.get('refresh_lines', '?')} shard refreshes logged."]
    if info.get("gaps"):
        lines.append("No samples between minutes " + ", ".join(f"{a:.1f}-{b:.1f}" for a, b in info["gaps"])
                     + ": the sampler and the run were stopped then (SIGSTOP from outside; the machine is shared).")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=2000, help="training steps (default 2000)")
    p.add_argument("--minutes", type=float, default=60.0, help="stop (SIGTERM) after this long (default 60)")
    p.add_argument("--sample-every", type=float, default=60.0, help="seconds between samples (default 60)")
    p.add_argument("--add-every", type=float, default=180.0, help="seconds between new logs (default 180)")
    p.add_argument("--frames", type=int, default=64, help="frames per log (default 64: 8 clips of 8)")
    p.add_argument("--num-workers", type=int, default=2, help="data.num_workers (default 2)")
    p.add_argument("--refresh-every", type=int, default=200, help="data.refresh_every (default 200 steps)")
    p.add_argument("--checkpoint-every", type=int, default=100, help="trainer.checkpoint_every (default 100)")
    p.add_argument("--max-rss-slope", type=float, default=20.0, help="MiB/h over the second half that counts as growth")
    p.add_argument("--max-disk-slope", type=float, default=5.0, help="MiB/h of tmp / run dir that counts as growth")
    p.add_argument("--max-count-rise", type=int, default=8, help="fds / threads rise over the second half that counts")
    p.add_argument("--workdir", type=Path, default=None, help="default: outputs/soak/<time>")
    p.add_argument("--keep", action="store_true", help="keep shards, logs and the run folder afterwards")
    p.add_argument("--render", type=Path, default=None, metavar="SUMMARY",
                   help="only rewrite the table of a finished run from its summary.json (with these thresholds)")
    args = p.parse_args(argv)
    if args.render is not None:
        done = json.loads(args.render.read_text())
        args.sample_every = float(done["info"]["args"]["sample_every"])
        log = args.render.parent / "train.log"
        if "refresh_lines" not in done["info"] and log.is_file():
            lines = log.read_text().splitlines()
            done["info"]["refresh_lines"] = sum("shards: refresh at step" in line for line in lines)
        report(args.render.parent, done["samples"], done["info"], args)
        return 0

    work = args.workdir or ROOT / "outputs" / "soak" / time.strftime("%Y%m%d-%H%M%S")
    rec, shards, run, tmp = work / "rec", work / "shards", work / "run", work / "tmp"
    for d in (rec, tmp):
        d.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", TMPDIR=str(tmp), PYTHONPATH=str(ROOT))
    cli = [sys.executable, "-m", "bootstap.cli"]
    logs = open(work / "watch.log", "w"), open(work / "train.log", "w")

    write_log(rec / "log-000.mcap", 0, args.frames)
    watch = subprocess.Popen([*cli, "ingest", "--watch", str(rec), "--out", str(shards), "--clip-len", "8",
                              "--clips-per-shard", "4", "--workers", "1", "--poll-seconds", "5"],
                             env=env, stdout=logs[0], stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 300
    while manifest_state(shards)[1] == 0:
        if watch.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"soak: the watcher made no shards from {rec} (see {work / 'watch.log'})")
        time.sleep(1)

    train = subprocess.Popen([*cli, "train", "experiment=debug", "eval=none", f"data.real=[{shards}]",
                              f"data.refresh_every={args.refresh_every}", f"data.num_workers={args.num_workers}",
                              f"trainer.steps={args.steps}", f"trainer.checkpoint_every={args.checkpoint_every}",
                              "logging.log_every=10", "trainer.threads=1", f"hydra.run.dir={run}"],
                             env=env, stdout=logs[1], stderr=subprocess.STDOUT)
    t0 = time.monotonic()
    samples, added, ended, next_sample, next_add = [], 0, "steps done", t0 + args.sample_every, t0 + args.add_every
    try:
        while train.poll() is None:
            now = time.monotonic()
            if now - t0 > args.minutes * 60:
                ended = f"--minutes {args.minutes:g} reached (SIGTERM)"
                train.send_signal(signal.SIGTERM)
                train.wait(timeout=300)
                break
            if now >= next_add:
                added += 1
                write_log(rec / f"log-{added:03d}.mcap", added, args.frames)
                next_add = max(next_add + args.add_every, now + args.add_every / 2)  # no burst after a stall
            if now >= next_sample:
                version, n_shards = manifest_state(shards)
                tree = process_tree(train.pid)
                samples.append({"minute": round((now - t0) / 60, 2), "step": last_step(run / "metrics.jsonl"),
                                "manifest_version": version, "shards": n_shards, **tree,
                                "tmp_mib": du_mib(tmp), "run_mib": du_mib(run, skip=("metrics.jsonl",)),
                                "metrics_kib": _size(run / "metrics.jsonl") / 1024,
                                "watcher_rss_mib": process_tree(watch.pid)["rss_mib"]})
                print(json.dumps(samples[-1]), flush=True)
                while next_sample <= now:  # a sampler that was stopped (SIGSTOP) skips what it missed
                    next_sample += args.sample_every
            time.sleep(min(1.0, max(0.05, min(next_sample, next_add) - time.monotonic())))
    finally:
        if train.poll() is None:
            train.kill()
        watch.send_signal(signal.SIGTERM)
        try:
            watch.wait(timeout=120)
        except subprocess.TimeoutExpired:
            watch.kill()
        for f in logs:
            f.close()

    info = {"ended": ended, "step": last_step(run / "metrics.jsonl"), "minutes": (time.monotonic() - t0) / 60,
            "logs_added": added, "manifest_version": manifest_state(shards)[0], "train_rc": train.returncode,
            "watch_rc": watch.returncode, "refresh_lines": sum("shards: refresh at step" in line for line in
                                                               (work / "train.log").read_text().splitlines()),
            "args": {k: str(v) for k, v in vars(args).items()}}
    verdict = report(work, samples, info, args)
    if not args.keep:
        import shutil

        for d in (rec, shards, run / "checkpoints", tmp):
            shutil.rmtree(d, ignore_errors=True)
    return 0 if train.returncode == 0 and not any(v["growth"] for v in verdict.values()) else 1


def drop_catch_up(samples: list[dict], every_s: float) -> list[dict]:
    """Samples taken less than half an interval after the previous one (a sampler catching up after it was
    stopped, as by a SIGSTOP to every Python process of a shared machine) say nothing new: leave them out."""
    kept: list[dict] = []
    for s in samples:
        if not kept or (s["minute"] - kept[-1]["minute"]) * 60 >= every_s / 2:
            kept.append(s)
    return kept


def report(work: Path, samples: list[dict], info: dict, args: argparse.Namespace) -> dict:
    """samples.csv, summary.json and table.md in `work`; prints the table and what grew. Returns the verdict."""
    samples = drop_catch_up(samples, args.sample_every)
    if len(samples) < 2:
        raise SystemExit(f"soak: only {len(samples)} sample(s); run longer (train log: {work / 'train.log'})")
    gaps = [(a["minute"], b["minute"]) for a, b in zip(samples, samples[1:])
            if (b["minute"] - a["minute"]) * 60 > 1.5 * args.sample_every]
    info = {**info, "gaps": gaps}
    verdict = judge(samples, args.max_rss_slope, args.max_disk_slope, args.max_count_rise)
    with open(work / "samples.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows({k: s[k] for k in FIELDS} for s in samples)
    (work / "summary.json").write_text(json.dumps({"info": info, "growth": verdict, "samples": samples}, indent=1))
    text = table(samples, verdict, info)
    (work / "table.md").write_text(text)
    print(text)
    growth = [k for k, v in verdict.items() if v["growth"]]
    print("growth flagged: " + ", ".join(growth) if growth else "no growth flagged")
    return verdict


if __name__ == "__main__":
    raise SystemExit(main())
