"""`bootstap label`'s server and command: the API's answers (JSON 4xx, never a traceback; nothing served
by a path from the request), misuse that exits 2 with one line, and a server killed mid-session that the
same command resumes."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from bootstap.cli import main as cli
from bootstap.label.clips import LabelClip
from bootstap.label.export import write_set
from bootstap.label.propose import Proposer
from bootstap.label.server import create_app
from bootstap.label.session import Session
from media_files import write_mp4
from model import TAPNext
from model.checkpoint import export_checkpoint
from model.tracker import TrackResult

REPO = Path(__file__).resolve().parents[1]


class StillTracker:
    """Every query stays where it is, visible."""

    def track(self, video, queries, online=True):
        q = np.asarray(queries, np.float32)
        tracks = np.repeat(q[:, None, 1:], len(video), 1)
        return TrackResult(tracks, np.ones(tracks.shape[:2], bool), np.ones(tracks.shape[:2], np.float32), video.shape[1:3])


class BrokenTracker:
    def track(self, video, queries, online=True):
        raise RuntimeError("the model fell over")


def make_app(tmp_path: Path, tracker=None):
    rng = np.random.default_rng(0)
    frames = cv2.GaussianBlur(rng.random((12 * 24, 32, 3)).astype(np.float32), (0, 0), 2) * 2000
    frames = np.clip(frames - frames.mean() + 128, 0, 255).astype(np.uint8).reshape(12, 24, 32, 3)
    clips = [LabelClip(f"c{i}", frames[6 * i:6 * i + 6], 6 * i, np.arange(6) / 10.0) for i in range(2)]
    prov = {"input": "/data/x.mp4", "topic": None, "source_frames": 12, "source_size_wh": [32, 24]}
    s = Session.open(clips, {}, tmp_path / "set.label.json", Proposer(tracker or StillTracker(), [c.frames for c in clips]),
                     prov)
    app = create_app(s, lambda: write_set(s, tmp_path / "set.pkl"))
    return s, app.test_client()


def moving_video(path: Path, frames: int = 24, h: int = 48, w: int = 64) -> Path:
    """A smooth random texture panning left 1 px per frame."""
    rng = np.random.default_rng(1)
    big = cv2.GaussianBlur(rng.random((h, w + frames, 3)).astype(np.float32), (0, 0), 1.5)
    big = np.clip((big - big.mean()) * 900 + 128, 0, 255).astype(np.uint8)
    return write_mp4(path, [np.ascontiguousarray(big[:, t:t + w]) for t in range(frames)])


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
    return export_checkpoint(model, tmp_path_factory.mktemp("ckpt") / "tiny.pt")


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    return moving_video(tmp_path_factory.mktemp("video") / "pan.mp4")


# ----------------------------------------------------------------------------- the API
def test_edits_through_the_api(tmp_path):
    s, client = make_app(tmp_path)
    r = client.post("/api/clips/1/points", json={"t": 2, "x": 10.5, "y": 7.25})
    assert r.status_code == 200 and r.json["index"] == 1
    pid = r.json["id"]
    (p,) = r.json["points"]
    assert p["state"] == "proposed" and p["track"][5] == [10.5, 7.25] and p["keyframes"] == [[2, 10.5, 7.25]]
    r = client.post(f"/api/clips/1/points/{pid}/keyframe", json={"t": 4, "x": 12.0, "y": 7.25})
    assert r.json["points"][0]["state"] == "corrected" and r.json["points"][0]["track"][4] == [12.0, 7.25]
    r = client.post(f"/api/clips/1/points/{pid}/visibility", json={"t": 3, "visible": False})
    assert r.json["points"][0]["visible"] == [True] * 3 + [False] * 3
    r = client.post(f"/api/clips/1/points/{pid}/accept", json={"accepted": True})
    assert r.json["points"][0]["state"] == "accepted" and r.json["counts"]["accepted"] == 1 and r.json["undo"] == 4
    r = client.post("/api/export")
    assert r.json["videos"] == 1 and (tmp_path / "set.pkl").exists()
    r = client.delete(f"/api/clips/1/points/{pid}")
    assert r.json["points"] == []
    r = client.post("/api/clips/1/undo")
    assert r.json["id"] == pid and r.json["points"][0]["state"] == "accepted"
    assert json.loads(s.path.read_text())["points"][1][0]["state"] == "accepted"  # saved as it went
    img = cv2.imdecode(np.frombuffer(client.get("/api/clips/1/frames/5.jpg").data, np.uint8), cv2.IMREAD_COLOR)
    err = [np.abs(img[..., ::-1].astype(int) - f).mean() for f in s.clips[1].frames]
    assert np.argmin(err) == 5 and err[5] < 16  # that frame, as JPEG
    page = client.get("/")
    assert page.status_code == 200 and b"bootstap label" in page.data
    assert client.get("/static/app.js").status_code == 200 and client.get("/static/style.css").status_code == 200


@pytest.mark.parametrize("method, url, body, code, match", [
    ("GET", "/api/clips/2", None, 404, "no clip 2"),
    ("GET", "/api/clips/0/frames/6.jpg", None, 404, "no frame 6 in clip 0"),
    ("GET", "/api/clips/9/frames/0.jpg", None, 404, "no clip 9"),
    ("GET", "/api/clips/-1", None, 404, "Not Found"),
    ("GET", "/api/clips/0/frames/0.png", None, 404, "Not Found"),
    ("POST", "/api/clips/0/points/5/keyframe", {"t": 0, "x": 1, "y": 1}, 404, "no point 5"),
    ("DELETE", "/api/clips/0/points/5", None, 404, "no point 5"),
    ("POST", "/api/clips/0/points", None, 400, "JSON object"),
    ("POST", "/api/clips/0/points", {"t": 0, "x": 1}, 400, "missing field"),
    ("POST", "/api/clips/0/points", {"t": "first", "x": 1, "y": 1}, 400, "integer frame index"),
    ("POST", "/api/clips/0/points", {"t": 0, "x": 40, "y": 1}, 400, "outside the 32x24 frame"),
    ("POST", "/api/clips/0/points", {"t": 9, "x": 1, "y": 1}, 404, "no frame 9"),
    ("PUT", "/api/clips/0/points", {"t": 0, "x": 1, "y": 1}, 405, "Method Not Allowed"),
    ("GET", "/static/../../pyproject.toml", None, 404, ""),
    ("GET", "/static/..%2f..%2fpyproject.toml", None, 404, ""),
    ("GET", "/static/index.html", None, 404, "no page file"),
    ("GET", "/bootstap/label/server.py", None, 404, "Not Found"),
    ("GET", "/api/clips/0/frames/..%2f..%2f..%2fetc%2fpasswd", None, 404, "Not Found"),
])
def test_requests_that_cannot_be_answered_get_json_4xx(tmp_path, method, url, body, code, match):
    _, client = make_app(tmp_path)
    r = client.open(url, method=method, json=body)
    assert r.status_code == code and r.is_json, (r.status_code, r.data[:200])
    assert match in r.json["error"] and "Traceback" not in r.get_data(as_text=True)


def test_a_big_body_and_a_failing_tracker(tmp_path):
    s, client = make_app(tmp_path, BrokenTracker())
    r = client.post("/api/clips/0/points", data=b"{" + b" " * 70000 + b"}", content_type="application/json")
    assert r.status_code == 413 and r.is_json
    r = client.post("/api/clips/0/points", json={"t": 0, "x": 1, "y": 1})
    assert r.status_code == 500 and r.json["error"] == "RuntimeError: the model fell over"
    assert "Traceback" not in r.get_data(as_text=True) and not s.points[0]
    assert json.loads(s.path.read_text())["points"] == [[], []]  # nothing half-made was saved


# ----------------------------------------------------------------------------- misuse: exit 2, one line
def _one_line_error(capsys, args) -> str:
    rc = cli(["label", *args])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("bootstap label: error: "), (rc, err)
    return lines[0]


def test_which_hosts_get_the_warning():  # without --host: 127.0.0.1 (the port-in-use line below says so)
    from bootstap.cli.video.label_cmd import loopback

    assert loopback("127.0.0.1") and loopback("::1") and loopback("localhost")
    assert not loopback("0.0.0.0") and not loopback("192.168.1.5") and not loopback("robot.local")


def test_misuse_exits_2_with_one_line(tmp_path, video, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert "cannot write in" in _one_line_error(capsys, [str(video), "--out", str(blocker / "set.pkl")])
    assert "is a folder" in _one_line_error(capsys, [str(video), "--out", str(tmp_path)])
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(os.urandom(4096))
    assert str(bad) in _one_line_error(capsys, [str(bad), "--out", str(tmp_path / "s.pkl"), "--no-serve"])
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    assert "empty" in _one_line_error(capsys, [str(empty), "--out", str(tmp_path / "s.pkl"), "--no-serve"])
    assert "none.mp4 does not exist" in _one_line_error(capsys, [str(tmp_path / "none.mp4"), "--out", str(tmp_path / "s.pkl")])
    assert "--clips must be >= 1" in _one_line_error(capsys, [str(video), "--out", str(tmp_path / "s.pkl"), "--clips", "0"])
    assert "--size" in _one_line_error(capsys, [str(video), "--out", str(tmp_path / "s.pkl"), "--size", "huge"])
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        line = _one_line_error(capsys, [str(video), "--out", str(tmp_path / "s.pkl"), "--port", str(port)])
        assert f"port {port} on 127.0.0.1 is in use" in line
    assert cli(["label", str(video), "--out", str(tmp_path / "s.pkl"), "--no-serve", "--clip-len", "8"]) == 0
    capsys.readouterr()
    line = _one_line_error(capsys, [str(video), "--out", str(tmp_path / "s.pkl"), "--no-serve", "--clip-len", "6"])
    assert "clip_len 8 there, 6 now" in line


# ----------------------------------------------------------------------------- kill and resume
def _start(args: list[str], env: dict) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "bootstap.cli", "label", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    deadline = time.monotonic() + 60
    lines = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 1.0)
        if ready:
            line = proc.stdout.readline()
            lines.append(line)
            m = re.search(r"open (http://\S+)", line)
            if m:
                return proc, m.group(1)
        if proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"no address: {''.join(lines)} {proc.stderr.read()}")


def _call(url: str, method: str = "GET", body: dict | None = None) -> dict:
    req = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return json.loads(r.read())


def test_killed_server_resumes_with_the_same_command(tmp_path, video, tiny_ckpt, capsys):
    out = tmp_path / "sets" / "pan.pkl"
    args = [str(video), "--out", str(out), "--clip-len", "8", "--clips", "2", "--checkpoint", str(tiny_ckpt)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc, url = _start([*args, "--port", "0", "--host", "0.0.0.0"], env)
    url = url.replace("0.0.0.0", "127.0.0.1")
    try:
        pid = _call(url + "api/clips/1/points", "POST", {"t": 3, "x": 20.0, "y": 30.0})["id"]
        _call(url + f"api/clips/1/points/{pid}/keyframe", "POST", {"t": 7, "x": 15.5, "y": 30.0})
        _call(url + f"api/clips/1/points/{pid}/visibility", "POST", {"t": 6, "visible": False})
        before = _call(url + f"api/clips/1/points/{pid}/accept", "POST", {"accepted": True})["points"]
    finally:
        proc.send_signal(signal.SIGKILL)  # no clean stop: only what was saved survives
        proc.wait(30)
    assert "warning: listening on 0.0.0.0, not only on this machine" in proc.stderr.read()
    sidecar = tmp_path / "sets" / "pan.label.json"
    assert not out.exists() and sidecar.exists()
    assert cli(["label", *args, "--no-serve"]) == 0  # the same command, reopened (writing the set, not serving)
    assert f"wrote {out} (1 accepted points in 1 clips)" in capsys.readouterr().out
    saved = json.loads(sidecar.read_text())
    assert saved["points"] == [[], before] and saved["provenance"]["checkpoints"] == [str(tiny_ckpt)]
    from bootstap.data.labeled.tapvid import iter_raw

    ((name, entry),) = iter_raw(out)
    assert name == "pan-000016" and entry["occluded"][0].tolist() == [not v for v in before[0]["visible"]]
    assert entry["occluded"][0, 6:].all() and np.allclose(entry["points"][0, 7] * [64, 48], [15.5, 30.0])
