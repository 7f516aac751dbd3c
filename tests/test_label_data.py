"""`bootstap label` below the page: clips cut from videos, image folders and MCAP topics on ingest's grid,
the blend of forward and backward runs between keyframes, edits and undo, the sidecar resume, and the set
written to the TAP-Vid pickle that the repo's reader gives back exactly."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from bootstap.data.labeled.tapvid import iter_raw, load_tapvid
from bootstap.label.clips import FrameSize, LabelClip, read_clips, spread
from bootstap.label.export import json_path, write_set
from bootstap.label.points import Point
from bootstap.label.propose import Proposer
from bootstap.label.session import Session, SessionError, sidecar_path
from media_files import frame_id_of, pattern, ros2_rgb_stream, write_mp4, write_ros2
from model.tracker import TrackResult


class StepTracker:
    """Moves every query +1 px in x per frame of the video it is given (so, backward: +1 per earlier frame);
    visible probability 0.9 forward, 0.2 backward."""

    def track(self, video, queries, online=True):
        t = len(video)
        q = np.asarray(queries, np.float32)
        tracks = q[:, None, 1:] + np.stack([np.arange(t), np.zeros(t)], -1)[None].astype(np.float32)
        prob = np.full((len(q), t), 0.9 if self.forward(video) else 0.2, np.float32)
        return TrackResult(tracks, prob > 0.5, prob, video.shape[1:3])

    @staticmethod
    def forward(video) -> bool:  # the test clips count up in their first pixel: reversed clips count down
        return len(video) < 2 or int(video[1, 0, 0, 0]) > int(video[0, 0, 0, 0])


def counting_clip(t: int = 20, h: int = 24, w: int = 32, name: str = "c") -> LabelClip:
    frames = np.zeros((t, h, w, 3), np.uint8)
    frames[:, 0, 0, 0] = np.arange(t) * 5
    return LabelClip(name, frames, 100, np.arange(t) / 10.0)


def session(tmp_path: Path, clips=None, tracker=None, settings=None) -> Session:
    clips = clips or [counting_clip(), counting_clip(name="d")]
    prop = Proposer(tracker or StepTracker(), [c.frames for c in clips])
    prov = {"input": "/data/x.mp4", "topic": None, "source_frames": 400, "source_size_wh": [32, 24],
            "checkpoints": ["fake"], "refine": ["none"]}
    return Session.open(clips, settings or {"clip_len": 20}, tmp_path / "set.label.json", prop, prov)


# ----------------------------------------------------------------------------- clips
def test_frame_size_parse_and_apply():
    assert FrameSize.parse("512") == FrameSize(512) and str(FrameSize.parse("640x360")) == "640x360"
    assert FrameSize.parse("source").long_side is None
    for bad in ("0", "big", "8x8", "-3"):
        with pytest.raises(ValueError, match="--size"):
            FrameSize.parse(bad)
    frame = np.zeros((300, 800, 3), np.uint8)
    assert FrameSize(400).apply(frame).shape == (150, 400, 3)
    assert FrameSize(1000).apply(frame).shape == (300, 800, 3)  # never upscaled
    assert FrameSize(None, (64, 48)).apply(frame).shape == (48, 64, 3)


def test_spread_takes_first_and_last():
    assert spread(10, 3) == [0, 4, 9] or spread(10, 3) == [0, 5, 9]
    assert spread(2, 5) == [0, 1] and spread(7, 1) == [0]


def test_video_clips_are_on_ingest_grid_and_spread(tmp_path):
    path = write_mp4(tmp_path / "v.mp4", [pattern(48, 64, i) for i in range(24)])
    clips, src = read_clips(str(path), None, 4, 3, FrameSize(32))
    assert [c.start for c in clips] == [0, 8, 20]  # grid 0, 4, ..., 20; positions 0, 2, 5
    assert src.frames == 24 and src.size_wh == (64, 48) and src.topic is None
    for c in clips:
        assert c.frames.shape == (4, 24, 32, 3)
        assert [frame_id_of(float(f[..., 2].mean())) for f in c.frames] == list(range(c.start, c.start + 4))
        assert c.describe()["source_frames"] == [c.start, c.start + 4]


def test_image_folder_and_mcap_topic(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(12):
        cv2.imwrite(str(folder / f"f{i}.png"), cv2.cvtColor(pattern(24, 32, i), cv2.COLOR_RGB2BGR))
    clips, src = read_clips(str(folder), None, 5, 5, FrameSize())
    assert src.kind == "frames" and [c.start for c in clips] == [0, 5]  # natural order: f2 before f10
    assert [frame_id_of(float(f[..., 2].mean())) for f in clips[1].frames] == [5, 6, 7, 8, 9]

    log = write_ros2(tmp_path / "run.mcap", {"/cam/image_raw": ros2_rgb_stream(20)})
    clips, src = read_clips(str(log), None, 6, 2, FrameSize())
    assert src.topic == "/cam/image_raw" and [c.start for c in clips] == [0, 12]
    assert [frame_id_of(float(f[..., 2].mean())) for f in clips[1].frames] == list(range(12, 18))
    assert clips[1].log_time_ns is not None and clips[1].describe()["log_time_ns"][0] > 0
    with pytest.raises(ValueError, match="/cam/nope"):
        read_clips(str(log), "/cam/nope", 6, 2, FrameSize())
    with pytest.raises(ValueError, match="too short"):
        read_clips(str(log), None, 40, 2, FrameSize())
    with pytest.raises(ValueError, match="--topic is for MCAP"):
        read_clips(str(folder), "/cam", 5, 1, FrameSize())


# ----------------------------------------------------------------------------- points and proposals
def test_visibility_events_override_from_their_frame():
    p = Point.new(0, 10, 2, 5.0, 5.0)
    p.tracked_visible[7] = False
    assert p.visible().tolist() == [True] * 7 + [False] + [True] * 2
    p.events[3] = False
    p.events[6] = True
    assert p.visible().tolist() == [True] * 3 + [False] * 3 + [True] * 4
    assert Point.from_json(p.to_json(), 10).visible().tolist() == p.visible().tolist()
    with pytest.raises(ValueError, match="point 0"):
        Point.from_json(p.to_json(), 12)


def test_proposal_blends_forward_and_backward_between_keyframes(tmp_path):
    s = session(tmp_path)
    p = s.add(0, 5, 10.0, 8.0)
    x = p.track[:, 0]
    assert np.allclose(x[5:], 10 + np.arange(15))  # forward from the click
    assert np.allclose(x[:5], 10 + (5 - np.arange(5)))  # backward: +1 per earlier frame
    assert p.tracked_visible[6:].all() and not p.tracked_visible[:5].any()
    p = s.correct(0, p.id, 15, 30.0, 8.0)
    x = p.track[:, 0]
    t = np.arange(5, 16)
    w = (t - 5) / 10
    expect = (1 - w) * (10 + (t - 5)) + w * (30 + (15 - t))  # forward from 5, backward from 15, blended by time
    assert np.allclose(x[5:16], expect) and x[15] == 30 and np.allclose(x[16:], 31 + np.arange(4))
    assert np.allclose(x[:5], 10 + (5 - np.arange(5)))  # untouched before the first keyframe
    vis = p.tracked_visible[5:15]  # at a keyframe itself, its forward run
    assert vis.tolist() == (((1 - w) * 0.9 + w * 0.2) > 0.5)[:-1].tolist() and p.tracked_visible[15]
    assert p.state == "corrected" and s.proposer.calls == 4  # forward + backward from each keyframe, once


# ----------------------------------------------------------------------------- edits, undo, resume
def test_edits_undo_and_resume_from_the_sidecar(tmp_path):
    s = session(tmp_path)
    a = s.add(0, 0, 3.0, 4.0)
    b = s.add(1, 2, 6.0, 7.0)
    s.correct(0, a.id, 10, 20.0, 4.0)
    s.set_visible(0, a.id, 12, False)
    s.accept(0, a.id)
    s.delete(1, b.id)
    assert s.points[0][a.id].state == "accepted" and not s.points[1]
    assert s.undo(1) == b.id and b.id in s.points[1]  # the delete, undone
    s.set_visible(0, a.id, 14, True)
    assert s.points[0][a.id].state == "corrected"  # an edit after accepting
    s.undo(0)
    assert s.points[0][a.id].state == "accepted"
    saved = json.loads(s.path.read_text())
    assert saved["format"] == "bootstap-label" and len(saved["points"][0]) == 1

    again = session(tmp_path)  # the same command, run again
    pa, mine = again.points[0][a.id], s.points[0][a.id]
    assert np.array_equal(pa.track, mine.track) and pa.keyframes == mine.keyframes and pa.events == mine.events
    assert pa.state == "accepted" and b.id in again.points[1]
    assert again.undo(0) == a.id and again.points[0][a.id].state == "corrected"  # undo survives the restart
    assert again.add(0, 1, 1.0, 1.0).id == 2  # ids go on
    assert session(tmp_path).add(1, 1, 1.0, 1.0).id == 3  # also when the last edit before a kill was an add


def test_sidecar_of_other_settings_or_clips_is_refused(tmp_path):
    s = session(tmp_path)
    s.add(0, 0, 3.0, 4.0)
    with pytest.raises(SessionError, match='clip_len 20 there, 24 now'):
        session(tmp_path, settings={"clip_len": 24})
    with pytest.raises(SessionError, match="other clips"):
        session(tmp_path, clips=[counting_clip(t=21), counting_clip(name="d")])


def test_bad_edits_name_the_problem(tmp_path):
    s = session(tmp_path)
    p = s.add(0, 0, 3.0, 4.0)
    for call, match in ((lambda: s.add(2, 0, 1, 1), "no clip 2"), (lambda: s.add(0, 20, 1, 1), "no frame 20"),
                        (lambda: s.add(0, 0, 32.0, 1), "outside the 32x24 frame"),
                        (lambda: s.correct(0, 9, 0, 1, 1), "no point 9"),
                        (lambda: s.set_visible(0, p.id, -1, False), "no frame -1")):
        with pytest.raises((LookupError, ValueError), match=match):
            call()
    assert s.undo(1) is None


# ----------------------------------------------------------------------------- the labeled set
def test_set_round_trips_through_the_tapvid_reader(tmp_path):
    s = session(tmp_path)
    a = s.add(0, 3, 2.5, 4.25)
    s.correct(0, a.id, 9, 12.75, 10.5)
    s.set_visible(0, a.id, 11, False)
    s.set_visible(0, a.id, 14, True)
    s.accept(0, a.id)
    b = s.add(0, 0, 20.0, 20.0)  # left proposed: not in the set
    c = s.add(1, 19, 30.5, 23.5)
    s.accept(1, c.id)
    out = tmp_path / "set.pkl"
    assert write_set(s, out) == {"videos": 2, "points": 2}
    raw = dict(iter_raw(out))
    assert list(raw) == ["c", "d"]
    pa = s.points[0][a.id]
    assert np.array_equal(raw["c"]["points"][0], pa.track / np.array([32, 24], np.float32))
    in_view = (pa.track[:, 0] < 32) & (pa.track[:, 1] < 24)
    assert raw["c"]["occluded"][0].tolist() == (~pa.visible() | ~in_view).tolist()
    assert raw["c"]["occluded"][0, 11:14].all() and not raw["c"]["occluded"][0, 9]
    assert np.array_equal(raw["c"]["video"], s.clips[0].frames) and raw["c"]["points"].shape == (1, 20, 2)
    clips = load_tapvid(out, size=None)  # what `bootstap eval data.path=set.pkl eval.resolution=null` reads
    assert np.allclose(clips[0].tracks[0], pa.track, atol=1e-4)
    meta = json.loads(json_path(out).read_text())
    assert meta["tool"].startswith("bootstap ") and meta["checkpoints"] == ["fake"] and meta["input"] == "/data/x.mp4"
    kept = meta["clips"][0]
    assert kept["source_frames"] == [100, 120] and kept["time_s"] == [0.0, 1.9]
    assert [p["id"] for p in kept["points"]] == [a.id, b.id]
    assert kept["points"][0]["keyframes"] == [[3, 2.5, 4.25], [9, 12.75, 10.5]]
    assert kept["points"][0]["visibility_events"] == [[11, False], [14, True]]


def test_nothing_written_without_an_accepted_point(tmp_path):
    s = session(tmp_path)
    s.add(0, 0, 3.0, 4.0)
    assert write_set(s, tmp_path / "set.pkl") == {"videos": 0, "points": 0}
    assert not (tmp_path / "set.pkl").exists()
    assert sidecar_path(tmp_path / "set.pkl") == tmp_path / "set.label.json"
