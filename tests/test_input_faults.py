"""Faults of the surroundings and of the inputs in `ingest` and `track` (issue 24 §4, §5): a shard or manifest
write that fails (a file-size limit) is one line naming the file, exit 2, and the manifest on disk lists only
complete shards; a faststart mp4 cut in half is tracked over the frames that decode, and says how many of how
many the container claims."""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from media_files import pattern, write_mp4
from train_runs import cli_env, run_cli

from bootstap.data.store.manifest import read_manifest

pytestmark = pytest.mark.usefixtures("one_thread")


def _limit_file_size(limit: int):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def _ingest(args: list[str], cwd: Path, limit: int | None = None) -> subprocess.CompletedProcess:
    if limit is None:
        return run_cli(["ingest", *args], cwd)
    return subprocess.run([sys.executable, "-m", "bootstap.cli", "ingest", *args], cwd=cwd, env=cli_env(),
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=None if limit is None else _limit_file_size(limit))


def _noise_video(path: Path, n: int, h: int = 96, w: int = 128) -> Path:
    rng = np.random.default_rng(0)  # noise: shards far larger than a manifest
    return write_mp4(path, [(rng.random((h, w, 3)) * 255).astype(np.uint8) for _ in range(n)], fps=10)


def _leftovers(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if p.name.endswith(".tmp") or p.name.startswith(".tmp-"))


def _one_error(res: subprocess.CompletedProcess) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr[-3000:])
    errors = [line for line in res.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr[-3000:]
    assert errors[0].startswith("bootstap ingest: error: "), errors[0]
    return errors[0]


def test_a_shard_write_that_fails_is_one_line_and_the_manifest_keeps_only_complete_shards(tmp_path):
    write_mp4(tmp_path / "a.mp4", [pattern(48, 64, i) for i in range(16)], fps=10)
    _noise_video(tmp_path / "b.mp4", 16)
    out = tmp_path / "shards"
    args = ["--out", str(out), "--clip-len", "8", "--workers", "1"]
    assert _ingest([str(tmp_path / "a.mp4"), *args], tmp_path).returncode == 0
    before = (out / "manifest.json").read_text()
    biggest = max(p.stat().st_size for p in out.glob("*.tar"))
    assert len(before) < biggest  # the limit below lets a manifest through, not B's shard
    res = _ingest([str(tmp_path / "b.mp4"), *args], tmp_path, limit=biggest + 4096)
    line = _one_error(res)
    assert "could not write" in line and "b-" in line and ".tar" in line and "File too large" in line, line
    assert (out / "manifest.json").read_text() == before  # A's complete shards, as before
    m = read_manifest(out / "manifest.json")
    assert sorted(s["name"] for s in m["shards"]) == sorted(p.name for p in out.glob("*.tar"))  # B left none
    assert _leftovers(out) == []
    again = _ingest([str(tmp_path / "b.mp4"), *args], tmp_path)  # the failure was not B's: it is not 'skipped'
    assert again.returncode == 0, again.stderr[-2000:]
    m = read_manifest(out / "manifest.json")
    assert m["skipped"] == [] and m["total_clips"] == 4 and all((out / s["name"]).is_file() for s in m["shards"])


def test_a_manifest_write_that_fails_is_one_line_and_keeps_the_previous_manifest(tmp_path):
    write_mp4(tmp_path / "a.mp4", [pattern(16, 16, i) for i in range(8)], fps=10)
    write_mp4(tmp_path / "b.mp4", [pattern(16, 16, 5 + i) for i in range(8)], fps=10)
    out = tmp_path / "shards"
    # a long --topics list (videos ignore it) makes every manifest larger than a shard, so a limit between
    # the two lets the shards through and stops the manifest
    args = ["--out", str(out), "--clip-len", "4", "--workers", "1", "--topics", *(f"/robot/camera_{k:04d}/image_raw/compressed" for k in range(400))]
    assert _ingest([str(tmp_path / "a.mp4"), *args], tmp_path).returncode == 0
    before = (out / "manifest.json").read_text()
    biggest = max(p.stat().st_size for p in out.glob("*.tar"))
    limit = biggest + 1024
    assert limit < len(before)
    line = _one_error(_ingest([str(tmp_path / "b.mp4"), *args], tmp_path, limit=limit))
    assert f"could not write {out / 'manifest.json'}: File too large" in line, line
    assert (out / "manifest.json").read_text() == before
    m = read_manifest(out / "manifest.json")
    assert [Path(k).name for k in m["inputs"]] == ["a.mp4"] and all((out / s["name"]).is_file() for s in m["shards"])
    assert _leftovers(out) == []


# ------------------------------------------------------------------ track: a faststart mp4 cut in half
def test_track_on_a_truncated_faststart_mp4_says_how_many_frames_decoded(tmp_path):
    from corpus import faststart_mp4

    full = faststart_mp4(tmp_path / "full.mp4", n=64)
    cut = tmp_path / "half.mp4"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    import av

    decoded = 0
    with av.open(str(cut)) as c:  # what really decodes, counted independently of the project's reader
        try:
            for _ in c.decode(video=0):
                decoded += 1
        except av.error.InvalidDataError:  # the packet the cut runs through
            pass
    assert 0 < decoded < 64
    res = run_cli(["track", str(cut), "--grid", "2", "--out", str(tmp_path / "t")], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    said = [line for line in (res.stdout + res.stderr).splitlines() if "decoded" in line and str(cut) in line]
    assert len(said) == 1 and f"decoded {decoded} of 64 frames" in said[0], res.stdout + res.stderr
    meta = json.loads((tmp_path / "t" / "tracks.json").read_text())
    assert meta["frames"] == decoded and meta["decoded_frames"] == decoded and meta["claimed_frames"] == 64


# ------------------------------------------------------------------ a camera topic whose image size changes
AT = 10  # the first frame of the new size


def _resizing_log(path: Path, kind: str = "raw", n: int = 24) -> Path:
    """/cam/a: frames 0-9 at 48x32, frames 10-23 at 32x24 (0.1 s apart); raw rgb8 or JPEG."""
    from corpus import ros2_log
    from media_files import jpeg, raw_fields

    def frame(i):
        img = pattern(32, 48, i) if i < AT else pattern(24, 32, i)
        return ("raw", raw_fields(img, "rgb8")) if kind == "raw" else ("compressed", {"format": "jpeg", "data": jpeg(img)})

    return ros2_log(path, {"/cam/a": [frame(i) for i in range(n)]})


def _change_text() -> str:
    from media_files import T0

    return f"frame size changes at frame {AT} (t={T0 / 1e9 + AT / 10:.3f} s) from 48x32 to 32x24"


@pytest.mark.parametrize("kind", ["raw", "jpeg"])
def test_ingest_cuts_a_topic_at_a_size_change_and_says_so_once(tmp_path, kind):
    from media_files import T0

    from bootstap.data.intake.ingest import main as ingest
    from bootstap.data.store.shards import iter_samples

    log = _resizing_log(tmp_path / "resize.mcap", kind)
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "6", "--workers", "1"]) == 0
    m = read_manifest(out / "manifest.json")
    said = [s for s in m["skipped"] if "size" in s["reason"]]
    assert len(said) == 1 and said[0]["item"] == f"{log}:/cam/a" and _change_text() in said[0]["reason"], m["skipped"]
    topic = m["inputs"][str(log)]["topics"]["/cam/a"]
    assert topic["size_changes"] == [{"frame": AT, "time_s": T0 / 1e9 + AT / 10, "from": "48x32", "to": "32x24"}]
    metas = sorted((json.loads(s["json"]) for sh in m["shards"] for s in iter_samples(str(out / sh["name"]))),
                   key=lambda r: r["start"])
    # cut: the segment before the change gives clip 0-5; the one after starts at the change (10-15, 16-21)
    starts = [round((r["start"] - T0 / 1e9) * 10) for r in metas]
    assert starts == [0, AT, AT + 6] and [(r["width"], r["height"]) for r in metas] == [(48, 32), (32, 24), (32, 24)]


def test_training_clips_never_span_a_size_change(tmp_path):
    from bootstap.data.core.types import ClipSampling
    from bootstap.data.robot.mcap_source import McapClipSource

    log = _resizing_log(tmp_path / "resize.mcap")
    fixed = McapClipSource([str(log)], sampling=ClipSampling(length=6, random_start=False))
    it = iter(fixed)
    starts = sorted(round(float(next(it).timestamps[0] - _t0()) * 10) for _ in range(3))
    assert starts == [0, AT, AT + 6]
    src = McapClipSource([str(log)], sampling=ClipSampling(length=6, random_start=True), seed=3)
    it = iter(src)
    clips = [next(it) for _ in range(30)]
    sizes = {c.frames.shape[1:3] for c in clips}
    assert sizes == {(32, 48), (24, 32)}  # both segments are drawn from
    for c in clips:  # no clip holds frames from both sides of the change
        idx = np.round((c.timestamps - _t0()) * 10).astype(int)
        assert idx.max() < AT or idx.min() >= AT, idx
    items = src.skips.items
    assert len(items) == 1 and _change_text() in items[0]["reason"], items


def _t0() -> float:
    from media_files import T0

    return T0 / 1e9


def test_track_stops_at_a_size_change_and_says_where(tmp_path):
    log = _resizing_log(tmp_path / "resize.mcap")
    res = run_cli(["track", str(log), "--grid", "2", "--out", str(tmp_path / "t")], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]  # was: 'error: all input arrays must have the same shape'
    said = [line for line in res.stdout.splitlines() if "frame size changes" in line]
    assert len(said) == 1 and _change_text() in said[0] and f"tracking frames 0-{AT - 1}" in said[0], res.stdout
    meta = json.loads((tmp_path / "t" / "tracks.json").read_text())
    assert meta["frames"] == AT and meta["size_hw"] == [32, 48]


def test_inspect_lists_a_size_change(tmp_path, capsys):
    from bootstap.data.intake.inspect import main as inspect

    log = _resizing_log(tmp_path / "resize.mcap")
    assert inspect([str(log), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["camera_topics"]
    assert row["size_changes"] == [{"frame": AT, "time_s": _t0() + AT / 10, "from": "48x32", "to": "32x24"}]
    assert inspect([str(log)]) == 0
    assert f"/cam/a: {_change_text()}" in capsys.readouterr().out
