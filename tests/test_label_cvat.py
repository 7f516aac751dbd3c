"""CVAT for video 1.1 point tracks: a set exported and imported again gives the same tracks; files written by
hand to CVAT's schema import to known points (interpolation, occluded, outside, frame numbering, scale)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bootstap.label.clips import LabelClip
from bootstap.label.cvat import CvatError, export_cvat, import_cvat
from bootstap.label.points import Point
from bootstap.label.session import Session

H, W = 24, 32  # label size; the "recorded" size is 64x48 unless a test says otherwise


def session(tmp_path: Path, name: str = "s", source_wh=(64, 48), starts=(100, 200), frames: int = 20) -> Session:
    clips = [LabelClip(f"clip{s}", np.zeros((frames, H, W, 3), np.uint8), s, np.arange(frames) / 10.0) for s in starts]
    prov = {"input": "/data/my_log.mp4", "topic": None, "source_frames": 400, "source_size_wh": list(source_wh)}
    return Session.open(clips, {}, tmp_path / f"{name}.label.json", None, prov)


def labeled(tmp_path: Path, source_wh=(64, 48)) -> Session:
    """Three points: proposed, corrected (occluded 8-12), accepted; positions off the half-pixel grid."""
    s = session(tmp_path, "a", source_wh)
    rng = np.random.default_rng(3)
    for c, pid, state in ((0, 0, "proposed"), (0, 1, "corrected"), (1, 2, "accepted")):
        p = Point.new(pid, 20, 4, 5.0, 6.0)
        p.track = (rng.random((20, 2)) * [W - 1, H - 1]).astype(np.float32)
        p.keyframes = {4: tuple(map(float, p.track[4])), 15: tuple(map(float, p.track[15]))}
        if state != "proposed":
            p.edited = True
            p.events = {8: False, 13: True}
        p.accepted = state == "accepted"
        s.put(c, p)
    s.save()
    return s


@pytest.mark.parametrize("source_wh", [(32, 24), (64, 48), (96, 80)])
def test_export_then_import_gives_the_same_tracks(tmp_path, source_wh):
    a = labeled(tmp_path, source_wh)
    xml = tmp_path / "tracks.xml"
    assert export_cvat(a, xml) == 3
    b = session(tmp_path, "b", source_wh)
    counts = import_cvat(b, xml)
    assert counts == {"tracks": 3, "points": 3, "skipped": 0, "other_shapes": 0}
    for c in (0, 1):
        mine, theirs = list(a.points[c].values()), list(b.points[c].values())
        assert len(mine) == len(theirs)
        for p, q in zip(mine, theirs):
            if source_wh == (32, 24):  # same size: exact
                assert np.array_equal(q.track, p.track)
            assert np.allclose(q.track, p.track, atol=1e-4)
            assert q.visible().tolist() == p.visible().tolist()
            assert set(q.keyframes) == set(p.keyframes) | {0}  # CVAT starts every track with a keyframe
            assert q.state == ("proposed" if p.state == "proposed" else "accepted")
    again = import_cvat(b, xml)  # the same file again replaces its points
    assert again["points"] == 3 and sum(len(p) for p in b.points) == 3


HAND_WRITTEN = """<?xml version="1.0" encoding="utf-8"?>
<annotations>
  <version>1.1</version>
  <meta>
    <task>
      <id>7</id><name>my_log</name><size>400</size><mode>interpolation</mode><overlap>0</overlap>
      <start_frame>0</start_frame><stop_frame>399</stop_frame><frame_filter></frame_filter>
      <labels><label><name>point</name><attributes></attributes></label></labels>
      <original_size><width>64</width><height>48</height></original_size>
    </task>
    <dumped>2024-05-01 10:00:00.000000+00:00</dumped>
  </meta>
  <track id="0" label="point" source="manual">
    <points frame="100" outside="0" occluded="0" keyframe="1" points="10.00,20.00" z_order="0"></points>
    <points frame="110" outside="0" occluded="0" keyframe="1" points="30.00,20.00" z_order="0"></points>
    <points frame="112" outside="0" occluded="1" keyframe="1" points="30.00,20.00" z_order="0"></points>
    <points frame="116" outside="1" occluded="0" keyframe="1" points="30.00,20.00" z_order="0"></points>
  </track>
  <track id="1" label="point" source="auto">
    <points frame="205" outside="0" occluded="0" keyframe="1" points="1.00,1.00;5.00,5.00" z_order="0"></points>
  </track>
  <track id="2" label="car" source="manual">
    <box frame="100" outside="0" occluded="0" keyframe="1" xtl="1" ytl="1" xbr="9" ybr="9" z_order="0"></box>
  </track>
  <track id="3" label="point" source="manual">
    <points frame="300" outside="0" occluded="0" keyframe="1" points="4.00,4.00" z_order="0"></points>
    <points frame="310" outside="1" occluded="0" keyframe="1" points="4.00,4.00" z_order="0"></points>
  </track>
</annotations>
"""


def test_hand_written_file_imports_to_known_points(tmp_path):
    xml = tmp_path / "cvat.xml"
    xml.write_text(HAND_WRITTEN)
    s = session(tmp_path)
    counts = import_cvat(s, xml)
    assert counts == {"tracks": 3, "points": 3, "skipped": 1, "other_shapes": 1}
    (p,) = s.points[0].values()  # clip 0 holds source frames 100-119, at half the recorded size
    x = np.concatenate([10 + 2 * np.arange(11), [30] * 9])  # interpolated 100 -> 110, then held
    assert np.allclose(p.track, np.stack([x, np.full(20, 20.0)], -1) / 2)
    assert p.visible().tolist() == [True] * 12 + [False] * 8  # occluded from 112, outside from 116
    assert sorted(p.keyframes) == [0, 10, 12, 16] and p.state == "accepted" and p.origin == "cvat:0"
    q0, q1 = s.points[1].values()  # one shape of two points: two tracks; present from 205 to the end
    assert q0.visible().tolist() == [False] * 5 + [True] * 15
    assert np.allclose(q0.track[5:], [0.5, 0.5]) and np.allclose(q1.track[5:], [2.5, 2.5])
    assert q0.state == "proposed" and {q0.origin, q1.origin} == {"cvat:1.0", "cvat:1.1"}


def test_frame_filter_and_start_frame_map_to_source_frames(tmp_path):
    xml = tmp_path / "cvat.xml"
    xml.write_text(HAND_WRITTEN.replace("<start_frame>0</start_frame>", "<start_frame>90</start_frame>")
                   .replace("<frame_filter></frame_filter>", "<frame_filter>step=2</frame_filter>")
                   .replace('frame="100"', 'frame="5"').replace('frame="110"', 'frame="10"')
                   .replace('frame="112"', 'frame="14"').replace('frame="116"', 'frame="20"'))
    s = session(tmp_path)
    import_cvat(s, xml)
    (p,) = s.points[0].values()  # CVAT frame f is source frame 90 + 2 f: 100, 110, 118, 130
    vis = p.visible()
    assert vis[0] and not vis[1] and vis[10] and not vis[18] and vis[16]  # odd source frames are not in the task
    assert np.isclose(p.track[10, 0], 15.0) and np.isclose(p.track[6, 0], 11.0)  # CVAT frame 8: 3/5 of 10 -> 30


@pytest.mark.parametrize("text, match", [
    ("<annotations><version>1.1</version><image id='0' name='a.png'/></annotations>", "CVAT for video 1.1"),
    ("<annotations><version>2.0</version></annotations>", "not a CVAT 1.1 file"),
    ("<annotations><version>1.1</version><track id='4' label='p'><points frame='1' points='oops'/></track>"
     "</annotations>", "track 4"),
    ("not xml at all", "not readable XML"),
])
def test_bad_files_name_the_problem(tmp_path, text, match):
    xml = tmp_path / "bad.xml"
    xml.write_text(text)
    with pytest.raises(CvatError, match=match) as e:
        import_cvat(session(tmp_path), xml)
    assert str(xml) in str(e.value) and "\n" not in str(e.value)
