"""Stalls (issue 24 §2): nothing that stops answering hangs a run.

* Object storage: a read from a server that accepts the connection and never answers fails within
  ``data.storage.timeout_s`` x (1 + ``data.storage.retries``) with one line naming the URL; the object is then
  skipped and counted, and the good input beside it still gives clips (`remote.open_read`, the video source,
  `bootstap train`).
* Data workers: a worker that produces nothing for ``data.worker_timeout`` seconds is named in one line with the
  input it last opened; the run stops with exit 2 keeping its last checkpoint, and resumes exactly once the
  input answers (`bootstap/train/feed/loader.py`).
* A FIFO (named pipe) among the inputs, which blocks whoever opens it, is skipped at scan time with one line.
"""

from __future__ import annotations

import contextlib
import http.server
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from http_ranges import send_ranged
from media_files import pattern, write_mp4
from train_runs import TINY_OVERRIDES, cli_env, losses, rows, run_cli

from augment import AugmentConfig
from bootstap.data.core import remote
from bootstap.data.core.inputs import InputError, classify_lenient, classify_one
from bootstap.data.core.types import ClipSampling
from bootstap.train.run import checkpointing as ckpt
from bootstap.train.feed.loader import DataStall, MakerSpec, WorkerFeed
from bootstap.train.train_config import ConfigError, DataConf, TrainConf, validate


@pytest.fixture(autouse=True)
def _storage_defaults():
    """Each test configures its own storage options; none leak into the next (or into CLI subprocesses)."""
    os.environ.pop(remote.ENV_VAR, None)
    remote.forget()
    yield
    os.environ.pop(remote.ENV_VAR, None)
    remote.forget()


@contextlib.contextmanager
def silent_server():
    """http://127.0.0.1:PORT of a server that accepts every connection and never sends a byte."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(16)
    held, done = [], threading.Event()

    def accept():
        while not done.is_set():
            try:
                conn, _ = sock.accept()
            except OSError:
                return
            held.append(conn)  # kept open, never answered

    threading.Thread(target=accept, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        done.set()
        sock.close()
        for conn in held:
            conn.close()


@contextlib.contextmanager
def stalling_server(root: Path):
    """A file server that answers HEAD and whole-object GETs (the start-up checks) but holds every range
    request (the reads) unanswered while ``state["answer"]`` is False: object storage that stops answering."""
    state = {"answer": False, "held": 0}
    release = threading.Event()

    class Handler(http.server.BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def _body(self):
            path = root / self.path.lstrip("/")
            return path.read_bytes() if path.is_file() else None

        def do_HEAD(self):
            data = self._body()
            self.send_response(200 if data is not None else 404)
            self.send_header("Content-Length", str(len(data or b"")))
            self.send_header("Accept-Ranges", "bytes")
            self.end_headers()

        def do_GET(self):
            data = self._body()
            if data is None:
                self.send_error(404)
                return
            rng = self.headers.get("Range")
            if rng and not state["answer"]:
                state["held"] += 1
                release.wait()  # the connection stays open, nothing is sent
                return
            body, _ = send_ranged(self, data)
            self.wfile.write(body)

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    server.daemon_threads = True
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", state
    finally:
        release.set()
        server.shutdown()
        server.server_close()


def _video(path: Path, frames: int = 12, code: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_mp4(path, [pattern(24, 32, (code + i) % 25) for i in range(frames)])


def _bounded(fn, limit_s: float):
    """(result or exception, seconds) of ``fn()`` run in a thread; fails the test if it is not done in ``limit_s``
    (a hang must fail, not hang the suite)."""
    out = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as e:
            out["value"] = e

    t0 = time.monotonic()
    th = threading.Thread(target=target, daemon=True)
    th.start()
    th.join(limit_s)
    assert not th.is_alive(), f"still blocked after {limit_s} s"
    return out["value"], time.monotonic() - t0


# ---- object storage ---------------------------------------------------------------------------------------------


def test_a_read_from_a_server_that_never_answers_fails_in_bounded_time_naming_the_url():
    remote.configure(remote.StorageConf(timeout_s=1, retries=1))
    with silent_server() as base:
        url = f"{base}/videos/a.mp4"
        err, took = _bounded(lambda: remote.read_bytes(url), 30)
    assert isinstance(err, remote.RemoteError), err
    assert str(err) == (f"{url}: no answer within 1 s (2 tries; data.storage.timeout_s=1, data.storage.retries=1)")
    assert 2.0 <= took < 12.0  # both tries waited their second; no more


def test_storage_timeout_and_retries_are_checked():
    with pytest.raises(ValueError, match=r"data.storage.timeout_s must be > 0, got 0"):
        remote.StorageConf(timeout_s=0)
    with pytest.raises(ValueError, match=r"data.storage.retries must be >= 0, got -1"):
        remote.StorageConf(retries=-1)
    c = remote.conf_from_pairs(["timeout_s=5", "retries=0"])  # ingest --storage-option
    assert (c.timeout_s, c.retries, c.options) == (5, 0, {})
    assert remote.StorageConf().timeout_s == 60 and remote.StorageConf().retries == 2


def test_timeouts_reach_the_http_and_s3_clients():
    import aiohttp

    remote.configure(remote.StorageConf(timeout_s=7, retries=0, options={"client_kwargs": {"trust_env": True}}))
    http_opts = remote.storage_options("https")
    t = http_opts["client_kwargs"]["timeout"]
    assert isinstance(t, aiohttp.ClientTimeout) and (t.sock_connect, t.sock_read) == (7, 7)
    assert http_opts["client_kwargs"]["trust_env"] is True  # the user's own client keywords are kept
    s3 = remote.storage_options("s3")["config_kwargs"]
    assert (s3["connect_timeout"], s3["read_timeout"]) == (7, 7)


def test_a_dead_url_beside_a_good_video_is_skipped_counted_and_the_video_still_gives_clips(tmp_path):
    from bootstap.data.media.video import VideoClipSource

    good = _video(tmp_path / "good.mp4")
    remote.configure(remote.StorageConf(timeout_s=1, retries=0))
    with silent_server() as base:
        url = f"{base}/b.mp4"
        src = VideoClipSource([url, str(good)], sampling=ClipSampling(length=4, random_start=False))
        clip, took = _bounded(lambda: next(iter(src)), 30)
    assert not isinstance(clip, BaseException), clip
    assert clip.source == str(good) and clip.frames.shape[0] == 4
    assert src.skips.total == 1
    assert src.skips.items[0]["item"] == url and "no answer within 1 s" in src.skips.items[0]["reason"]
    assert took < 15


def test_train_skips_and_counts_an_object_whose_reads_stall(tmp_path):
    """data.num_workers=0: the stalled object's probe gives up after timeout x tries; the run trains on the
    local video beside it and counts the object in data_skipped."""
    served = _video(tmp_path / "served" / "walk.mp4", code=3)
    local = _video(tmp_path / "local" / "v.mp4", frames=16)
    run = tmp_path / "run"
    with stalling_server(served.parent) as (base, state):
        url = f"{base}/walk.mp4"
        res = run_cli(["train", *TINY_OVERRIDES, "trainer.steps=2", f"data.real=[{url},{local.parent}]",
                       "data.storage.timeout_s=1", "data.storage.retries=1", f"hydra.run.dir={run}"], tmp_path,
                      timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    assert state["held"] == 2  # two tries, both held
    said = [line for line in (res.stdout + res.stderr).splitlines() if f"skipped {url}" in line]
    assert len(said) == 1 and "no answer within 1 s (2 tries" in said[0], res.stderr[-3000:]
    assert [r["data_skipped"] for r in rows(run) if "loss" in r] == [1.0, 1.0]


# ---- data workers -----------------------------------------------------------------------------------------------


def test_worker_timeout_is_checked():
    assert DataConf.worker_timeout == 600.0
    cfg = TrainConf()
    cfg.data.real = []
    cfg.model.random_init, cfg.model.checkpoint = True, None
    cfg.data.worker_timeout = -1
    with pytest.raises(ConfigError, match=r"data.worker_timeout must be >= 0 \(0 = off\), got -1"):
        validate(cfg)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with contextlib.suppress(FileNotFoundError):  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    return False


def test_a_worker_blocked_in_a_decoder_is_named_with_its_input_and_killed(tmp_path, monkeypatch):
    """A test hook makes opening v1.mp4 (worker 1's file) block for ever inside the forked worker."""
    import av

    for k in range(2):
        _video(tmp_path / f"v{k}.mp4", code=7 * k)
    real_open = av.open

    def blocking_open(src, *a, **kw):
        if isinstance(src, str) and src.endswith("v1.mp4"):
            threading.Event().wait()
        return real_open(src, *a, **kw)

    monkeypatch.setattr(av, "open", blocking_open)
    d = DataConf(real=[str(tmp_path)], clip_len=4, num_queries=4, max_side=None)
    feed = WorkerFeed(MakerSpec(d, AugmentConfig(), (32, 32), 1, 0, seed=0), accum=1, num_workers=2, timeout=2)
    feed.next(0)  # worker 0's step
    pids = [w.pid for w in feed._it._workers]
    err, took = _bounded(lambda: feed.next(1), 30)
    assert isinstance(err, DataStall) and isinstance(err, ValueError), err  # the CLI: one line, exit 2
    assert str(err) == (f"data worker 1 produced nothing for 2 s (data.worker_timeout=2; last opened "
                        f"{tmp_path / 'v1.mp4'}); stopping; the last checkpoint is kept: fix or remove that input, "
                        "or raise data.worker_timeout, and rerun the same command to resume")
    assert 2.0 <= took < 10.0
    _, took = _bounded(feed.close, 30)
    assert took < 4  # the blocked worker is killed at once, not after the loader's shutdown wait
    assert not any(_alive(p) for p in pids)  # the blocked worker ignores SIGTERM: it was killed
    assert feed.state_dict()["num_workers"] == 2  # the state of the steps handed out stays readable


def _train_cmd(run, url, local, *extra):
    return [sys.executable, "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=6",
            "trainer.checkpoint_every=1", f"data.real=[{url},{local}]", "data.num_workers=2",
            "data.storage.timeout_s=600", f"hydra.run.dir={run}", *extra]


def _run_in_own_group(cmd, cwd, timeout):
    """(returncode, output, pgid) of a command in a new session; the test fails (never hangs) past ``timeout``."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError(f"`bootstap train` still running after {timeout} s")
    return proc.returncode, out, proc.pid


def _group_gone(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return True
    return False


def _stalled_run(tmp_path: Path, base: str, served: Path, local: Path) -> Path:
    """A run whose worker 1 reads the object served at ``base`` and stalls; checks the stop and returns the run."""
    url, run = f"{base}/{served.name}", tmp_path / "run"
    t0 = time.monotonic()
    rc, out, pgid = _run_in_own_group(_train_cmd(run, url, local.parent, "data.worker_timeout=3"), tmp_path, 180)
    took = time.monotonic() - t0
    assert rc == 2, out[-3000:]
    assert out.strip().splitlines()[-1] == (
        f"bootstap train: error: data worker 1 produced nothing for 3 s (data.worker_timeout=3; last opened {url}); "
        "stopping; the last checkpoint is kept: fix or remove that input, or raise data.worker_timeout, "
        "and rerun the same command to resume")
    assert "Traceback" not in out and out.count("produced nothing") == 1
    assert _group_gone(pgid)  # no worker left blocked behind the run
    kept = ckpt.latest(run / "checkpoints")
    assert kept.name == "step-0000001" and ckpt.load(kept)["counters"]["step"] == 1  # worker 0's step, saved
    assert [r["step"] for r in rows(run) if "loss" in r] == [1]
    print(f"start to exit 2: {took:.1f} s")
    print("\n".join(line for line in out.splitlines() if " - " in line)[-2000:])
    return run


@pytest.mark.slow  # 15-25 s on the shared 2-core machine; the mechanism's fast test is the WorkerFeed one above
def test_train_stops_with_exit_2_naming_a_stalled_worker(tmp_path):
    """Worker 1 reads an object whose range requests are never answered (storage timeout 600 s): after
    data.worker_timeout=3 s the run stops with exit 2 and one line naming worker 1 and the URL, no process is left,
    and the checkpoint of the step done is kept."""
    served = _video(tmp_path / "served" / "walk.mp4", code=3)
    local = _video(tmp_path / "local" / "v.mp4", frames=16)  # sorted before http://: worker 0's
    with stalling_server(served.parent) as (base, state):
        _stalled_run(tmp_path, base, served, local)
        assert state["held"] >= 1


@pytest.mark.slow
def test_a_stalled_run_resumes_exactly_once_the_store_answers(tmp_path):
    """After the stop above, the same command (the store answering again) finishes the run with the losses of an
    uninterrupted one."""
    served = _video(tmp_path / "served" / "walk.mp4", code=3)
    local = _video(tmp_path / "local" / "v.mp4", frames=16)
    full = tmp_path / "full"
    with stalling_server(served.parent) as (base, state):
        url = f"{base}/walk.mp4"
        run = _stalled_run(tmp_path, base, served, local)
        state["answer"] = True
        rc, out, _ = _run_in_own_group(_train_cmd(run, url, local.parent, "data.worker_timeout=3"), tmp_path, 180)
        assert rc == 0 and "resumed from" in out, out[-3000:]
        rc, out, _ = _run_in_own_group(_train_cmd(full, url, local.parent), tmp_path, 180)
        assert rc == 0, out[-3000:]
    assert losses(run) == losses(full) and len(losses(full)) == 6


# ---- FIFOs among the inputs -------------------------------------------------------------------------------------


def _fifo_folder(tmp_path: Path) -> Path:
    d = tmp_path / "videos"
    _video(d / "good.mp4", frames=16)
    os.mkfifo(d / "pipe.mp4")  # nobody ever writes to them: open() blocks
    os.mkfifo(d / "log.mcap")
    return d


def test_a_fifo_among_the_inputs_is_skipped_with_one_line(tmp_path):
    d = _fifo_folder(tmp_path)
    (found, skipped), took = _bounded(lambda: classify_lenient([str(d)], what="data.real"), 10)
    assert [i.path for i in found] == [str(d / "good.mp4")]
    fifo = "is a FIFO (named pipe), not a regular file"
    assert sorted((e.spec, e.reason) for e in skipped) == [(str(d / "log.mcap"), fifo), (str(d / "pipe.mp4"), fifo)]
    with pytest.raises(InputError) as e:
        classify_one(str(d / "pipe.mp4"), what="data.real")
    assert str(e.value) == f"data.real: {d / 'pipe.mp4'} is a FIFO (named pipe), not a regular file"


def test_train_and_ingest_end_with_a_fifo_among_the_inputs(tmp_path):
    """num_workers=0: nothing opens the FIFOs. Before, the MCAP reader's open() of log.mcap blocked `train` and
    `ingest` for ever (SIGTERM could not stop it: Python retries an open() that a signal interrupts)."""
    d = _fifo_folder(tmp_path)
    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, f"data.real=[{d}]", f"hydra.run.dir={run}"], tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    for name in ("pipe.mp4", "log.mcap"):
        assert f"{d / name}: is a FIFO (named pipe), not a regular file" in res.stdout + res.stderr
    assert [r["step"] for r in rows(run) if "loss" in r] == [1, 2]
    out = tmp_path / "shards"
    res = run_cli(["ingest", str(d), "--out", str(out), "--clip-len", "4", "--workers", "1"], tmp_path, timeout=120)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr[-3000:]
    assert "log.mcap: is a FIFO (named pipe), not a regular file" in res.stderr
    assert list(out.glob("*.tar"))
