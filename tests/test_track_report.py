"""`bootstap track-report` and its metrics (`bootstap.evaluation.long_footage`): hand-made tracks, a tiny panned video."""

import contextlib
import io
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from bootstap.cli import main as cli
from bootstap.evaluation import long_footage as lf

# ----------------------------------------------------------------------------- metrics, exact numbers


def path(*xy):
    """One point's track [1, T, 2] through the given (x, y) positions."""
    return np.array([xy], np.float64)


def test_axis_aligned_share_counts_long_visible_moves_near_an_axis():
    # moves: (3, 0.2) aligned; (3, 1) not; (1, 0) too short; (0, 4) aligned; (3, 0) into an invisible frame
    tracks = path((0, 0), (3, 0.2), (6, 1.2), (7, 1.2), (7, 5.2), (10, 5.2))
    visible = np.array([[True, True, True, True, True, False]])
    assert lf.axis_aligned_share(tracks, visible) == (2 / 3, 3)
    assert lf.axis_aligned_share(tracks, visible, min_move=0.5) == (3 / 4, 4)  # (1, 0) now counts, aligned
    assert lf.axis_aligned_share(tracks, visible, ratio=0.5) == (1.0, 3)  # 1/3 < 0.5: (3, 1) aligned too
    assert lf.axis_aligned_share(path((0, 0), (-3, -0.2)), np.ones((1, 2), bool)) == (1.0, 1)  # signs do not matter
    share, n = lf.axis_aligned_share(path((0, 0), (1, 1)), np.ones((1, 2), bool))
    assert math.isnan(share) and n == 0


def test_axis_aligned_share_of_random_directions_is_about_19_percent():
    assert lf.RANDOM_ALIGNED_SHARE == pytest.approx(0.1896, abs=1e-4)
    a = np.random.default_rng(0).uniform(0, 2 * np.pi, 200_000)
    tracks = np.zeros((len(a), 2, 2))
    tracks[:, 1] = 5 * np.stack([np.cos(a), np.sin(a)], -1)
    share, n = lf.axis_aligned_share(tracks, np.ones((len(a), 2), bool))
    assert n == len(a) and share == pytest.approx(lf.RANDOM_ALIGNED_SHARE, abs=0.003)


def test_axis_only_share_counts_one_coordinate_moves():
    # (1, 0.01) axis-only; (1, 0.2) not; (0.3, 0) too short; (0, -2) axis-only
    tracks = path((0, 0), (1, 0.01), (2, 0.21), (2.3, 0.21), (2.3, -1.79))
    visible = np.ones((1, 5), bool)
    assert lf.axis_only_share(tracks, visible) == (2 / 3, 3)
    assert lf.axis_only_share(tracks, visible, eps=0.005) == (1 / 3, 3)  # (1, 0.01) no longer one-axis
    visible[0, 2] = False  # drops the moves into and out of frame 2
    assert lf.axis_only_share(tracks, visible) == (1.0, 2)


def test_median_distance_over_frames_both_call_visible():
    ref = np.zeros((2, 3, 2))
    tracks = ref.copy()
    tracks[0, :, 0] = [1, 2, 30]
    tracks[1, :, 1] = [4, 5, 6]
    vis = np.ones((2, 3), bool)
    ref_vis = vis.copy()
    ref_vis[0, 2] = False  # the 30 px frame is not counted
    assert lf.median_distance(tracks, vis, ref, ref_vis) == 4.0  # median of 1, 2, 4, 5, 6
    assert math.isnan(lf.median_distance(tracks, np.zeros_like(vis), ref, ref_vis))


def test_boomerang_return_error_over_all_points_and_over_those_visible_at_the_end():
    queries = np.array([[0, 10, 10], [0, 20, 20], [0, 30, 30]], np.float32)
    tracks = np.repeat(queries[:, None, 1:], 5, 1).astype(np.float64)
    tracks[:, 1:4] += 7  # wander off, then come back:
    tracks[1, -1] += [3, 4]  # 5 px off
    tracks[2, -1] += [5, 12]  # 13 px off
    assert lf.return_errors(tracks, queries).tolist() == [0.0, 5.0, 13.0]
    vis = np.ones((3, 5), bool)
    assert lf.return_error(tracks, vis, queries) == (5.0, 5.0)
    vis[1, -1] = False  # counted in the first median (all points), not in the second
    assert lf.return_error(tracks, vis, queries) == (5.0, 6.5)
    vis[:, -1] = False
    err, err_vis = lf.return_error(tracks, vis, queries)
    assert err == 5.0 and math.isnan(err_vis)
    with pytest.raises(ValueError, match="frame 0"):
        lf.return_errors(tracks, queries + [[1, 0, 0]])


def test_boomerang_clip_plays_forward_then_back():
    frames = np.arange(4)[:, None, None, None] * np.ones((4, 2, 2, 3), np.uint8)
    assert lf.boomerang(frames)[:, 0, 0, 0].tolist() == [0, 1, 2, 3, 2, 1, 0]


def test_tracked_at_end_mean_move_border_share_and_late_slice():
    tracks = np.array([[(1, 1), (4, 5), (4, 5)], [(10, 10), (10, 10), (19.5, 10)]], np.float64)
    vis = np.array([[True, True, False], [True, True, True]])
    assert lf.tracked_at_end(vis) == 0.5
    assert lf.mean_move(tracks, vis) == pytest.approx((5 + 0 + 9.5) / 3)
    # image 20 (W) x 12 (H): (1, 1) and (19.5, 10) are within 2 px of the edge; 2 of the 5 visible points
    assert lf.border_share(tracks, vis, (12, 20)) == 2 / 5
    assert lf.late_slice(9) == slice(6, None) and lf.late_slice(3) == slice(2, None)


def test_track_metrics_whole_and_late():
    t = 9  # late = frames 6..8: two moves per point
    tracks = np.full((1, t, 2), [10.0, 50.0])  # away from the border of a 100 x 100 image
    tracks[0, 1:, 0] += np.cumsum([3] * 8)  # x only: axis-aligned and axis-only moves
    tracks[0, 8, 1] += 1.5  # ... except the last one, (3, 1.5): neither
    vis = np.ones((1, t), bool)
    q = np.array([[0, 10, 50]], np.float32)
    m = lf.track_metrics(tracks, vis, q, (100, 100), ref=(tracks, vis))
    assert m["axis_aligned_share"] == 7 / 8 and m["aligned_moves"] == 8 and m["late_axis_aligned_share"] == 1 / 2
    assert m["axis_only_share"] == 7 / 8 and m["moves"] == 8 and m["late_axis_only_share"] == 1 / 2
    assert m["median_px_to_lk"] == 0.0 and m["visible_at_end"] == 1.0 and m["mean_move_px"] == pytest.approx(
        (7 * 3 + math.hypot(3, 1.5)) / 8)
    assert m["late_border_share"] == 0.0 and "return_error_px" not in m
    m = lf.track_metrics(tracks, vis, q, (100, 100), boomerang_clip=True)
    assert math.isnan(m["median_px_to_lk"]) and m["return_error_px"] == pytest.approx(math.hypot(24, 1.5))
    assert m["return_error_visible_px"] == m["return_error_px"]


# ----------------------------------------------------------------------------- the command, end to end

def panned_frames(folder, t=12, h=64, w=80, step=(3, 1)):
    """A smooth random texture seen through a window moving `step` px per frame: a pure camera pan."""
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(cv2.resize(rng.integers(0, 255, (40, 50, 3)).astype(np.uint8), (200, 160),
                                      interpolation=cv2.INTER_CUBIC), (0, 0), 1.0)
    folder.mkdir()
    for i in range(t):
        x, y = 5 + step[0] * i, 10 + step[1] * i
        cv2.imwrite(str(folder / f"frame_{i}.png"), tex[y:y + h, x:x + w])
    return folder


@contextlib.contextmanager
def threads_kept():
    """`--threads 1` sets torch's and OpenCV's process-wide thread counts: put them back for the other tests."""
    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("track_report")
    video, out = panned_frames(d / "pan"), d / "out"
    stdout = io.StringIO()
    with threads_kept(), contextlib.redirect_stdout(stdout):
        rc = cli(["track-report", str(video), "--checkpoint", "bundled:ego-small", "--grid", "3", "--boomerang",
                  "--refine", "--out", str(out), "--threads", "1"])
    return rc, stdout.getvalue(), out


TRACKERS = ["lucas-kanade", "static", "ego-small", "ego-small+zncc"]
METRICS = ["axis_aligned_share", "aligned_moves", "late_axis_aligned_share", "axis_only_share", "moves",
           "late_axis_only_share", "median_px_to_lk", "visible_at_end", "mean_move_px", "late_border_share",
           "return_error_px", "return_error_visible_px"]


def test_track_report_writes_the_table_json_and_contact_sheets(report):
    rc, stdout, out = report
    assert rc == 0
    assert (out / "report.json").is_file() and (out / "report.md").is_file()
    assert sorted(p.name for p in out.glob("*.png")) == sorted(f"pan_{t}.png" for t in TRACKERS)
    doc = json.loads((out / "report.json").read_text())
    rec = doc["videos"]["pan"]
    assert rec["frames"] == 23 and rec["source_frames"] == 12 and rec["size_hw"] == [64, 80]
    assert list(rec["trackers"]) == TRACKERS
    for name, m in rec["trackers"].items():
        assert sorted(m) == sorted(METRICS), name
    header = "| video | tracker | axis-aligned % | late axis-aligned % | axis-only % | late axis-only % | " \
             "median px to LK | return error px | tracked at end % | mean move px |"
    assert header in stdout and header in (out / "report.md").read_text()
    assert sum(line.startswith("| pan (23 frames) |") for line in stdout.splitlines()) == 4


def test_track_report_lucas_kanade_comes_back_on_a_pure_pan(report):
    lk = json.loads((report[2] / "report.json").read_text())["videos"]["pan"]["trackers"]["lucas-kanade"]
    assert lk["return_error_px"] < 1.0
    assert lk["axis_aligned_share"] == 0.0 and lk["aligned_moves"] > 0  # (3, 1) px per frame is not axis-aligned
    assert lk["mean_move_px"] == pytest.approx(math.hypot(3, 1), abs=0.2)


def test_read_video_reads_only_the_first_frames(tmp_path):
    from bootstap.data.media.video_streams import read_video

    video = panned_frames(tmp_path / "v", t=5)
    frames, times = read_video(video, max_frames=3)
    assert frames.shape == (3, 64, 80, 3) and len(times) == 3
    assert np.array_equal(frames, read_video(video)[0][:3])


def test_track_report_missing_video_or_checkpoint_is_one_line_and_exit_2(tmp_path, capsys):
    missing = tmp_path / "nope.mp4"
    assert cli(["track-report", str(missing), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    junk = tmp_path / "junk.mp4"
    junk.write_text("not a video")
    assert cli(["track-report", str(junk), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(junk) in err and len(err.strip().splitlines()) == 1
    video = panned_frames(tmp_path / "v", t=3)
    ck = tmp_path / "missing.pt"
    with threads_kept():
        assert cli(["track-report", str(video), "--checkpoint", str(ck), "--out", str(tmp_path / "o"),
                    "--threads", "1"]) == 2
    err = capsys.readouterr().err
    assert str(ck) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()  # nothing was written


def test_old_script_calls_the_command_with_its_old_arguments(monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "scripts"))
    import track_report

    seen = []
    monkeypatch.setattr(track_report.track_report_cmd, "main", lambda argv: seen.append(argv) or 0)
    assert track_report.main(["--videos", "a.mp4", "b.mp4", "--checkpoints", "x.pt", "--boomerang", "--frames", "200",
                              "--grid", "4"]) == 0
    assert seen == [["a.mp4", "b.mp4", "--frames", "100", "--out", "track_report", "--grid", "4",
                     "--checkpoint", "x.pt", "--boomerang"]]
