"""Live ingestion: `bootstap ingest --watch` (watch.py) and shard sources that refresh (`data.refresh_every`)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from media_files import NS, pattern, ros2_rgb_stream, write_mp4, write_ros2
from train_runs import REPO, TINY_OVERRIDES, cli_env, run_cli

from bootstap.data.media import av_io
from bootstap.data.intake.ingest import main as ingest_main
from bootstap.data.core.inputs import Input, classify
from bootstap.data.store.manifest import read_manifest, stamp
from bootstap.data.store.shards import ShardClipSource
from bootstap.data.core.types import ClipSampling, NoUsableData
from bootstap.data.intake.watch import Watcher
from bootstap.train.run import checkpointing as ckpt
from bootstap.train.train_config import (
    ConfigError,
    DataConf,
    ModelConf,
    TrainConf,
    validate,
)

SETTINGS = {"clip_len": 8, "fps": None, "max_side": None, "topics": None, "clips_per_shard": 1,
            "encoder": av_io.encoder_name()}
INGEST = ["--clip-len", "8", "--clips-per-shard", "1", "--workers", "1"]


def mcap_bytes(tmp: Path, name: str, n: int = 16) -> bytes:
    p = write_ros2(tmp / name, {"/cam/a": ros2_rgb_stream(n, dt_ns=NS // 10)})
    data = p.read_bytes()
    p.unlink()
    return data


def wait_until(pred, timeout=60.0):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.02)


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_settle_rule_and_mcap_footer(tmp_path):
    """Driven poll by poll (a fake clock): a file is taken only once unchanged for the settle time, an MCAP
    only once it ends with the closing magic; a half-written MCAP never."""
    src, out, side = tmp_path / "rec", tmp_path / "out", tmp_path / "side"
    src.mkdir(), side.mkdir()
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, clock=clock)
    full = mcap_bytes(side, "a.mcap")
    (src / "a.mcap").write_bytes(full[: len(full) // 2])
    write_mp4(side / "v.mp4", [pattern(48, 64, i) for i in range(16)], fps=10)
    video = (side / "v.mp4").read_bytes()
    (src / "v.mp4").write_bytes(video[:1000])
    assert w.poll() == []  # first sight of both
    clock.t = 1.0
    with open(src / "v.mp4", "ab") as f:  # the video grows: its settle time starts again
        f.write(video[1000:])
    assert w.poll() == []
    clock.t = 2.5
    assert w.poll() == []  # the video: unchanged for 1.5 s < 2 s; the MCAP: stable but not closed
    clock.t = 3.0
    assert w.poll() == [str(src / "v.mp4")]
    with open(src / "a.mcap", "ab") as f:  # the MCAP's second half, with the footer
        f.write(full[len(full) // 2:])
    clock.t = 4.0
    assert w.poll() == []
    clock.t = 6.0
    assert w.poll() == [str(src / "a.mcap")]
    (src / "b.mcap").write_bytes(full[: len(full) - 3])  # stays half-written (no closing magic)
    for k in range(5):
        clock.t = 10.0 + 5 * k
        assert w.poll() == []
    m = manifest(out)
    assert m["version"] == 2 and m["total_clips"] == 4  # 16 frames -> 2 clips of 8, each input
    assert {Path(k).name for k in m["inputs"]} == {"v.mp4", "a.mcap"}
    assert sorted(s["added"] for s in m["shards"]) == [1, 1, 2, 2]


def test_watcher_thread_files_appearing_restart_and_stop(tmp_path):
    """A watcher thread while files appear: complete MCAP, video, an MCAP in two halves, one that stays half-written."""
    src, out, side = tmp_path / "rec", tmp_path / "out", tmp_path / "side"
    src.mkdir(), side.mkdir()
    w = Watcher(src, out, SETTINGS, poll_seconds=0.02, settle_seconds=0.1)
    th = threading.Thread(target=w.run)
    th.start()
    try:
        write_ros2(src / "a.mcap", {"/cam/a": ros2_rgb_stream(16, dt_ns=NS // 10)})
        # the video appears whole (a pause of the busy test machine mid-write would pass the 0.1 s settle time)
        os.replace(write_mp4(side / "v.mp4", [pattern(48, 64, i) for i in range(24)], fps=10), src / "v.mp4")
        wait_until(lambda: len(w.ingested) == 2)
        halves = mcap_bytes(side, "b.mcap", 8)
        (src / "b.mcap").write_bytes(halves[: len(halves) // 2])
        stuck = mcap_bytes(side, "c.mcap", 8)
        (src / "c.mcap").write_bytes(stuck[: len(stuck) // 2])
        n = w.polls
        wait_until(lambda: w.polls >= n + 15)  # 0.3 s of polls: longer than the settle time
        assert len(w.ingested) == 2
        with open(src / "b.mcap", "ab") as f:
            f.write(halves[len(halves) // 2:])
        wait_until(lambda: len(w.ingested) == 3)
        n = w.polls
        wait_until(lambda: w.polls >= n + 15)
    finally:
        w.stop.set()
        th.join(timeout=30)
    assert not th.is_alive()  # the stop event ends the loop
    assert [Path(p).name for p in w.ingested] == ["a.mcap", "v.mp4", "b.mcap"]
    m = manifest(out)
    assert m["total_clips"] == 2 + 3 + 1 and m["version"] == 3
    assert {Path(k).name for k in m["inputs"]} == {"a.mcap", "v.mp4", "b.mcap"}
    assert all((out / s["name"]).is_file() for s in m["shards"])

    text = (out / "manifest.json").read_text()
    prev = read_manifest(out / "manifest.json")
    again = Watcher(src, out, SETTINGS, prev["inputs"], prev, poll_seconds=0.01, settle_seconds=0.0, max_polls=3)
    assert again.run() == 0 and again.ingested == []  # a restart ingests nothing again
    assert (out / "manifest.json").read_text() == text  # and keeps the version


def test_the_stop_signal_handler_takes_no_lock(tmp_path):
    """The SIGTERM/SIGINT handler runs in the main thread between any two bytecodes, also while that thread
    holds the stop event's lock inside `Event.wait` (poll sleep). `Event.set` there waited on that lock for
    ever: a watcher in CI printed "stopping after the current file" and never stopped. The handler must not
    take it; the loop still ends within a poll slice."""
    (tmp_path / "rec").mkdir()
    w = Watcher(tmp_path / "rec", tmp_path / "out", SETTINGS, poll_seconds=30.0)
    done = threading.Event()
    with w.stop._cond:  # what the main thread holds at such a moment
        th = threading.Thread(target=lambda: (w.on_signal(signal.SIGTERM, None), done.set()), daemon=True)
        th.start()
        finished = done.wait(5)
    th.join(5)
    assert finished, "the signal handler waited on the stop event's lock"
    t0 = time.monotonic()
    assert w.run() == 0 and w.polls == 0  # a stop asked before the loop: no poll, the manifest written
    assert time.monotonic() - t0 < 5 and manifest(tmp_path / "out")["total_clips"] == 0

    late = Watcher(tmp_path / "rec", tmp_path / "out2", SETTINGS, poll_seconds=30.0)
    timer = threading.Timer(0.3, late.on_signal, (signal.SIGTERM, None))
    timer.start()
    t0 = time.monotonic()
    assert late.run() == 0 and late.polls == 1  # asked during the 30 s poll sleep: it ends within a slice
    assert time.monotonic() - t0 < 5


def test_cli_watch_max_polls_and_sigterm(tmp_path):
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    write_mp4(src / "v.mp4", [pattern(48, 64, i) for i in range(16)], fps=10)
    args = ["--watch", str(src), "--out", str(out), *INGEST, "--poll-seconds", "0.01", "--settle-seconds", "0"]
    assert ingest_main([*args, "--max-polls", "3"]) == 0
    assert manifest(out)["total_clips"] == 2
    assert ingest_main([str(src), *args]) == 2  # inputs and --watch together
    assert ingest_main(["--watch", str(tmp_path / "nope"), "--out", str(out), *INGEST]) == 2

    p = subprocess.Popen([sys.executable, "-m", "bootstap.cli", "ingest", *args[:-4], "--poll-seconds", "0.05"],
                         cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "watching" in p.stdout.readline()
        os.replace(write_mp4(tmp_path / "w.mp4", [pattern(48, 64, i) for i in range(8)], fps=10), src / "w.mp4")
        wait_until(lambda: manifest(out)["total_clips"] == 3)
        p.send_signal(signal.SIGTERM)
        rest, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "SIGTERM: stopping after the current file" in rest and "3 clips in 3 shards (manifest version 2)" in rest


def test_stamp_versions():
    base = {"shards": [{"name": "a.tar"}], "x": 1}
    v1 = stamp(base, None)
    assert v1["version"] == 1 and v1["shards"] == [{"name": "a.tar", "added": 1}]
    assert stamp(base, v1) == v1  # nothing changed: same version
    v2 = stamp({"shards": [{"name": "b.tar"}, {"name": "a.tar"}], "x": 1}, v1)
    assert v2["version"] == 2 and [(s["name"], s["added"]) for s in v2["shards"]] == [("b.tar", 2), ("a.tar", 1)]
    assert stamp({"shards": [{"name": "a.tar"}], "x": 2}, v2)["version"] == 3  # any change bumps


def make_shards(tmp_path, a_frames=24):
    """An ingest folder with input A (24 frames -> 3 one-clip shards); `add_b()` ingests B (2 shards)."""
    src, out = tmp_path / "rec", tmp_path / "shards"
    src.mkdir()
    write_mp4(src / "a.mp4", [pattern(48, 64, i % 25) for i in range(a_frames)], fps=10)
    assert ingest_main([str(src / "a.mp4"), "--out", str(out), *INGEST]) == 0

    def add_b():
        write_mp4(src / "b.mp4", [pattern(48, 64, 5 + i) for i in range(16)], fps=10)
        assert ingest_main([str(src / "b.mp4"), "--out", str(out), *INGEST]) == 0

    return out, add_b


@pytest.fixture
def shard_dir(tmp_path):
    return make_shards(tmp_path)


def draw(src, steps, rank_data=None):
    """(shard file name, key, frames) of one clip per step, calling set_step first, as BatchMaker does."""
    it, got = iter(src), []
    for s in steps:
        src.set_step(s)
        c = next(it)
        shard, key = c.source.rsplit(":", 1)
        got.append((Path(shard).name, key, c.frames))
    return got


def source(out, **kw):
    return ShardClipSource([str(out)], sampling=ClipSampling(length=8), shuffle_buffer=1, **kw)


def test_refresh_joins_current_epoch(shard_dir):
    out, add_b = shard_dir
    s, plain = source(out, refresh_every=2), source(out, refresh_every=0)
    got, plain_got = draw(s, [0]), draw(plain, [0])
    add_b()  # manifest version 1 -> 2 while the runs go on
    got += draw(s, range(1, 8))
    names = [g[0] for g in got]
    a = {n for n in names if n.startswith("a-")}
    b = {n for n in names if n.startswith("b-")}
    assert len(a) == 3 and len(b) == 2
    assert set(names[:3]) == a  # steps 0-2: epoch 0's own shards (step 1 is no refresh step)
    assert set(names[3:5]) == b  # the refresh at step 2 appended B's shards to epoch 0
    assert set(names[5:8]) <= a | b and s.epoch == 1
    st = s.state_dict()
    assert st["versions"] == {str(out / "manifest.json"): 2} and len(st["shards"]) == 5
    assert st["joins"] == []  # epoch 1 started with all 5

    plain_got += draw(plain, range(1, 8))  # without refresh, B never comes
    assert not [g for g in plain_got if g[0].startswith("b-")]


def test_a_worker_that_sees_every_other_step_still_refreshes(shard_dir):
    """With 2 DataLoader workers a maker sees steps 1, 3, 5, ... only: the refresh due at step 2
    happens at its next step (3), not never (odd steps are never multiples of 2)."""
    out, add_b = shard_dir
    s = source(out, refresh_every=2)
    draw(s, [1])
    add_b()
    names = [g[0] for g in draw(s, [3, 5, 7, 9])]
    assert {n for n in names if n.startswith("b-")}, names
    assert s.state_dict()["refreshed"] == 9 // 2  # the period of the last refresh (steps 8-9)


def test_refresh_resume_equals_uninterrupted(shard_dir):
    out, add_b = shard_dir
    ks = (1, 2, 3, 6)  # checkpoints before, at and after the refresh at step 2 (and in the next epoch)
    full, *runs = (source(out, refresh_every=2, seed=3) for _ in range(1 + len(ks)))
    ref = draw(full, [0])
    for a in runs:
        draw(a, [0])
    add_b()  # B appears after step 0 of every run
    ref += draw(full, range(1, 12))
    assert {n for n, _, _ in ref[3:5]} == {n for n, _, _ in ref if n.startswith("b-")}
    for k, a in zip(ks, runs):
        draw(a, range(1, k + 1))
        state = json.loads(json.dumps(a.state_dict()))  # through JSON, as a checkpoint stores it
        b = source(out, refresh_every=2, seed=3)
        b.load_state_dict(state)
        rest = draw(b, range(k + 1, 12))
        assert [(n, key) for n, key, _ in rest] == [(n, key) for n, key, _ in ref[k + 1:]], k
        assert all(np.array_equal(x[2], y[2]) for x, y in zip(rest, ref[k + 1:]))


def test_refresh_keeps_readers_disjoint(tmp_path):
    out, add_b = make_shards(tmp_path, 40)  # A: 5 shards
    r0, r1 = (source(out, refresh_every=1, rank=r, world_size=2) for r in (0, 1))
    first = draw(r0, [0]) + draw(r1, [0])
    add_b()
    # epoch 0 after the refresh at step 1: reader 0 owns ids 0, 2, 4 (A) and 6 (B), reader 1 owns 1, 3 (A) and 5 (B)
    g0, g1 = first[:1] + draw(r0, [1, 2, 3]), first[1:] + draw(r1, [1, 2])
    n0, n1 = {g[0] for g in g0}, {g[0] for g in g1}
    assert len(n0) == 4 and len(n1) == 3 and not n0 & n1
    assert len({n for n in n0 | n1 if n.startswith("b-")}) == 2
    assert r0.epoch == r1.epoch == 0
    assert r0.state_dict()["shards"] == r1.state_dict()["shards"]  # the same ids on both


def test_train_run_refreshes(shard_dir, tmp_path):
    """A CLI run with data.refresh_every: stop after 2 steps, ingest more, resume: the refresh at step 2 logs them."""
    out, add_b = shard_dir
    run_dir = tmp_path / "run"
    args = ["train", *TINY_OVERRIDES, f"data.real=[{out}]", "data.refresh_every=2", "trainer.steps=4",
            f"hydra.run.dir={run_dir}"]
    r = run_cli([*args, "trainer.stop_after=2"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    add_b()
    r = run_cli(args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    text = r.stdout + r.stderr
    assert "shards: refresh at step 2: manifest version 1 -> 2, 2 new shards (5 in force)" in text, text[-3000:]
    real = ckpt.load(ckpt.latest(run_dir / "checkpoints"))["data"][0]["real"]  # the data state after step 3
    assert real["versions"] == {str(out / "manifest.json"): 2} and len(real["shards"]) == 5
    # epoch 0 (A's 3 clips, all in the shuffle buffer when the refresh came) ended at step 2; step 3 drew from
    # epoch 1, which holds all 5 shards
    assert (real["epoch"], real["pos"], real["epoch_base"]) == (1, 1, 5)


def test_refresh_every_needs_shards(tmp_path):
    write_mp4(tmp_path / "v.mp4", [pattern(48, 64, i) for i in range(8)], fps=10)
    for real, refresh, msg in (([str(tmp_path / "v.mp4")], 2, "data.refresh_every re-reads tar shards"),
                               ([], -1, "data.refresh_every must be >= 0")):
        cfg = TrainConf(data=DataConf(real=real, refresh_every=refresh), model=ModelConf(checkpoint=None))
        with pytest.raises(ConfigError, match=msg):
            validate(cfg)


def test_manifest_is_the_folder_input(shard_dir, tmp_path):
    out, _ = shard_dir
    assert classify([str(out)]) == [Input("shards", str(out / "manifest.json"))]  # not its tar files
    m = manifest(out)
    by_file = draw(source(out / "manifest.json"), range(3))
    assert sorted(n for n, _, _ in by_file) == sorted(s["name"] for s in m["shards"])
    (out / "stray.tar").write_bytes((out / m["shards"][0]["name"]).read_bytes())  # not in the manifest: not read
    assert "stray.tar" not in {n for n, _, _ in draw(source(out), range(6))}
    bad = tmp_path / "bad" / "manifest.json"
    bad.parent.mkdir()
    bad.write_text("{")
    with pytest.raises(NoUsableData, match=r"no tar shard in .*bad.*unreadable manifest"):
        next(iter(source(bad.parent)))


def test_a_crashed_recording_is_salvaged_once_it_stops_growing(tmp_path):
    """A log whose recorder crashed never gets its footer: it is ingested (everything before the damage) once
    unchanged for --crashed-after seconds, and the manifest records that it was salvaged (issue 24 §1)."""
    src, out, side = tmp_path / "rec", tmp_path / "out", tmp_path / "side"
    src.mkdir(), side.mkdir()
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, crashed_after=60.0, clock=clock)
    p = write_ros2(side / "a.mcap", {"/cam/a": ros2_rgb_stream(24, dt_ns=NS // 10)}, chunk_size=4000)
    full = p.read_bytes()
    (src / "crashed.mcap").write_bytes(full[: 2 * len(full) // 3])  # small chunks: most frames are before the cut
    for t in (0.0, 10.0, 30.0, 59.0):  # stable, but not closed and not yet stale
        clock.t = t
        assert w.poll() == []
    clock.t = 61.0
    assert w.poll() == [str(src / "crashed.mcap")]
    m = manifest(out)
    assert m["total_clips"] >= 1 and m["skipped"] == []
    assert [Path(s["item"]).name for s in m["salvaged"]] == ["crashed.mcap"]
    clock.t = 200.0
    assert w.poll() == []  # ingested once


# ------------------------------------------------------------------ ROS 2 bags still being written (issue 24 §1)
def _ros2_bag(folder: Path, n: int) -> Path:
    from bag_files import write_bag
    from media_files import T0, raw_fields

    frames = [("raw", raw_fields(pattern(24, 32, i), "rgb8"), T0 + i * NS // 10, T0 + i * NS // 10 + 1000) for i in range(n)]
    return write_bag(folder, {"/cam/a": frames}, ros=2)


# Appends `extra` messages (copies of the last one, 0.1 s apart) in WAL mode and dies without closing the
# database, as a recorder killed mid-recording does: the rows are committed, but only in the -wal file.
_CRASH_IN_WAL = """
import os, sqlite3, sys
db, extra = sys.argv[1], int(sys.argv[2])
c = sqlite3.connect(db)
c.execute("PRAGMA journal_mode=WAL"); c.execute("PRAGMA wal_autocheckpoint=0")
tid, t, data = c.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id DESC LIMIT 1").fetchone()
for k in range(1, extra + 1):
    c.execute("INSERT INTO messages(topic_id, timestamp, data) VALUES (?, ?, ?)", (tid, t + k * 100_000_000, data))
c.commit()
os._exit(0)
"""

# Holds sqlite's write lock (RESERVED) on a database until stdin closes: a recorder that is alive but idle.
_HOLD_LOCK = """
import sqlite3, sys
c = sqlite3.connect(sys.argv[1], isolation_level=None)
c.execute("BEGIN IMMEDIATE")
print("locked", flush=True)
sys.stdin.read()
"""


def _poll_until_stale(w: Watcher, clock: Clock, path: Path) -> None:
    """Not taken while it looks unfinished (before --crashed-after), taken once when stale."""
    for t in (0.0, 10.0, 30.0, 59.0):
        clock.t = t
        assert w.poll() == [], t
    clock.t = 61.0
    assert w.poll() == [str(path)]
    clock.t = 200.0
    assert w.poll() == []


def _salvaged_bag(out: Path, path: Path, frames: int) -> dict:
    m = manifest(out)
    assert [s["item"] for s in m["salvaged"]] == [str(path)], m["salvaged"]
    rec = m["inputs"][str(path.resolve())]
    assert rec["status"] == "done" and rec["topics"]["/cam/a"]["frames"] == frames, rec
    assert m["total_clips"] == frames // 8 and all((out / s["name"]).is_file() for s in m["shards"])
    return m


def test_a_ros2_bag_without_metadata_is_read_from_its_db3_once_stale(tmp_path):
    """The recorder died before writing metadata.yaml: the folder waits out --crashed-after like an MCAP
    without its footer, then its messages are read from the .db3 (topics and types from its own tables)."""
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    bag = _ros2_bag(tmp_path / "run", 16)
    (bag / "metadata.yaml").unlink()
    os.replace(bag, src / "run")
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, crashed_after=60.0, clock=clock)
    _poll_until_stale(w, clock, src / "run")
    m = _salvaged_bag(out, src / "run", 16)
    assert "metadata.yaml" in m["salvaged"][0]["reason"] and m["skipped"] == []


def test_a_ros2_bag_with_a_write_ahead_log_gets_its_committed_messages(tmp_path):
    """A recorder killed in WAL mode leaves -wal/-shm beside the .db3, with committed rows that only the log
    holds: the bag is not taken while the log is there (until stale), and then every committed message is read,
    without changing the input's files."""
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    bag = _ros2_bag(tmp_path / "run", 16)
    subprocess.run([sys.executable, "-c", _CRASH_IN_WAL, str(bag / "run.db3"), "8"], check=True, timeout=60)
    assert (bag / "run.db3-wal").is_file()
    os.replace(bag, src / "run")
    before = {p.name: p.read_bytes() for p in (src / "run").iterdir()}
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, crashed_after=60.0, clock=clock)
    _poll_until_stale(w, clock, src / "run")
    m = _salvaged_bag(out, src / "run", 24)  # 16 in the database file + 8 only in its log
    assert "run.db3-wal" in m["salvaged"][0]["reason"]
    assert {p.name: p.read_bytes() for p in (src / "run").iterdir()} == before


def test_a_ros2_bag_whose_db3_is_locked_for_writing_waits(tmp_path):
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    bag = _ros2_bag(tmp_path / "run", 16)
    os.replace(bag, src / "run")
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(src / "run" / "run.db3")],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        clock = Clock()
        w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, crashed_after=60.0, clock=clock)
        _poll_until_stale(w, clock, src / "run")
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    m = _salvaged_bag(out, src / "run", 16)
    assert "locked" in m["salvaged"][0]["reason"]


def test_a_finished_ros2_bag_is_taken_after_the_settle_time(tmp_path):
    """The rule above does not hold back a bag that is complete (metadata.yaml, no log, no lock)."""
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    os.replace(_ros2_bag(tmp_path / "run", 16), src / "run")
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=2.0, crashed_after=60.0, clock=clock)
    assert w.poll() == []
    clock.t = 3.0
    assert w.poll() == [str(src / "run")]
    m = manifest(out)
    assert m["salvaged"] == [] and m["total_clips"] == 2


def test_a_broken_link_is_said_once_over_many_polls(tmp_path, capsys, caplog):
    """ingest --watch warned about the same looping link at every poll; once per link is enough."""
    src, out = tmp_path / "rec", tmp_path / "out"
    src.mkdir()
    write_mp4(src / "v.mp4", [pattern(48, 64, i) for i in range(8)], fps=10)
    (src / "a.mp4").symlink_to(src / "b.mp4")
    (src / "b.mp4").symlink_to(src / "a.mp4")
    clock = Clock()
    w = Watcher(src, out, SETTINGS, poll_seconds=1.0, settle_seconds=1.0, clock=clock)
    for k in range(6):
        clock.t = float(k)
        w.poll()
    text = capsys.readouterr().out + capsys.readouterr().err + caplog.text
    said = [line for line in text.splitlines() if "symbolic-link loop" in line]
    assert len(said) == 2 and sum(str(src / "a.mp4") in line for line in said) == 1, said
    assert manifest(out)["total_clips"] == 1
