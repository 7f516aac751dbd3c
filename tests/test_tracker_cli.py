"""model.Tracker and the `bootstap export` / `bootstap track` commands."""

import json

import numpy as np
import pytest
import torch

from bootstap.cli import main as cli
from model import TAPNext
from model.checkpoint import export_checkpoint, load_checkpoint
from model.tracker import Tracker, grid_points


def tiny(seed=0):
    torch.manual_seed(seed)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2).eval()


def video(t=6, h=48, w=80, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (t, h, w, 3), dtype=np.uint8)


def test_tracker_maps_coordinates_like_a_manual_model_call():
    m = tiny()
    frames = video()
    queries = np.array([[0, 10.0, 20.0], [3, 70.5, 5.25]], np.float32)  # (t, x, y) input px
    res = Tracker(m, decode="axis").track(frames, queries, online=False)  # the model's own decoding
    resized = np.stack([__import__("cv2").resize(f, (32, 32), interpolation=__import__("cv2").INTER_AREA) for f in frames])
    vid = torch.from_numpy(resized).float()[None] / 127.5 - 1
    q = torch.tensor([[[0, 20.0 * 32 / 48, 10.0 * 32 / 80], [3, 5.25 * 32 / 48, 70.5 * 32 / 80]]])
    with torch.no_grad():
        tracks, _, vis, _ = m(vid, q)
    expect_x = tracks[0, :, :, 1].T.numpy() * 80 / 32
    expect_y = tracks[0, :, :, 0].T.numpy() * 48 / 32
    assert np.allclose(res.tracks[..., 0], expect_x, atol=1e-4) and np.allclose(res.tracks[..., 1], expect_y, atol=1e-4)
    assert np.array_equal(res.visible, (vis[0, :, :, 0] > 0).T.numpy())
    assert res.tracks.shape == (2, 6, 2) and res.size == (48, 80)


def test_tracker_online_equals_offline_with_later_queries():
    m = tiny(1)
    frames = video(t=7)
    queries = np.array([[0, 5, 5], [2, 40, 30], [6, 79, 47]], np.float32)
    off = Tracker(m).track(frames, queries, online=False)
    on = Tracker(m).track(iter(list(frames)), queries, online=True)
    assert np.allclose(on.tracks, off.tracks, atol=1e-3)
    assert np.array_equal(on.visible, off.visible)


@pytest.mark.slow
def test_compiled_online_tracker_equals_eager():
    m = tiny(2)
    frames = video(t=12)
    queries = np.array([[0, 5, 5], [3, 40, 30]], np.float32)
    eager = Tracker(m).track(iter(list(frames)), queries, online=True)
    compiled = Tracker(m, compile=True).track(iter(list(frames)), queries, online=True)
    assert np.allclose(compiled.tracks, eager.tracks, atol=1e-3)
    assert np.allclose(compiled.visible_prob, eager.visible_prob, atol=1e-4)


def test_tracker_support_grid_and_bad_queries():
    m = tiny(2)
    frames = video()
    res = Tracker(m, support_grid=3).track(frames, np.array([[0, 5, 5]], np.float32))
    assert res.tracks.shape == (1, 6, 2)  # support points are tracked but not returned
    with pytest.raises(ValueError, match="non-negative integers"):
        Tracker(m).track(frames, np.array([[0.5, 5, 5]], np.float32))
    grid = grid_points((48, 80), 2)
    assert np.allclose(grid[:, 1:], [[20, 12], [60, 12], [20, 36], [60, 36]])


def test_export_command_round_trip(tmp_path, capsys):
    m = tiny(3)
    src = export_checkpoint(m, tmp_path / "m.pt")
    assert cli(["export", str(src), str(tmp_path / "m.npz")]) == 0
    assert cli(["export", str(tmp_path / "m.npz"), str(tmp_path / "official.pt"), "--format", "torch"]) == 0
    back = load_checkpoint(tmp_path / "official.pt")
    assert all(torch.equal(a, b) for a, b in zip(m.state_dict().values(), back.state_dict().values()))
    assert "depth 2, width 32" in capsys.readouterr().out
    (tmp_path / "bad.pt").write_bytes(b"garbage")
    assert cli(["export", str(tmp_path / "bad.pt"), str(tmp_path / "x.pt")]) == 2
    assert "bad.pt" in capsys.readouterr().err


def test_track_command_writes_predictions_overlay_and_sheet(tmp_path):
    from bootstap.evaluation.viz import write_video

    clip = tmp_path / "clip.mp4"
    write_video(clip, video(t=5, h=48, w=64), fps=10)
    ckpt = export_checkpoint(tiny(4), tmp_path / "m.pt")
    out = tmp_path / "out"
    assert cli(["track", str(clip), "0,10,10", "2,30,20", "--checkpoint", str(ckpt), "--out", str(out)]) == 0
    data = np.load(out / "tracks.npz")
    assert data["tracks"].shape == (2, 5, 2) and data["visible"].shape == (2, 5)
    meta = json.loads((out / "tracks.json").read_text())
    assert meta["frames"] == 5 and meta["size_hw"] == [48, 64] and len(meta["tracks"]) == 2
    assert (out / "overlay.mp4").stat().st_size > 0 and (out / "contact_sheet.png").stat().st_size > 0
    assert cli(["track", str(clip), "9,10,10", "--checkpoint", str(ckpt), "--out", str(out)]) == 2


def test_export_from_a_training_checkpoint_directory(tmp_path):
    from bootstap.train.run import checkpointing as run_ckpt

    teacher, student = tiny(5), tiny(6)
    run_ckpt.save(tmp_path / "run" / "checkpoints", 3, {"teacher": teacher.state_dict(),
                                                       "student": student.state_dict()}, "", {})
    assert cli(["export", str(tmp_path / "run"), str(tmp_path / "t.pt")]) == 0
    assert cli(["export", str(tmp_path / "run" / "checkpoints" / "step-0000003"), str(tmp_path / "s.pt"),
                "--student"]) == 0
    for name, ref in (("t.pt", teacher), ("s.pt", student)):
        got = load_checkpoint(tmp_path / name)
        assert all(torch.equal(a, b) for a, b in zip(ref.state_dict().values(), got.state_dict().values()))


def test_track_checks_queries_before_decoding_and_never_overwrites_silently(tmp_path, monkeypatch, capsys):
    from bootstap.cli.video import track_cmd
    from bootstap.evaluation.viz import write_video

    clip = tmp_path / "clip.mp4"
    write_video(clip, video(t=5, h=48, w=64), fps=10)
    ckpt = export_checkpoint(tiny(4), tmp_path / "m.pt")
    real_decode = track_cmd.decode_good

    def no_decode(path):
        raise AssertionError("decoded before the queries were checked")

    monkeypatch.setattr(track_cmd, "decode_good", no_decode)
    for query in ("0,70,10", "0,10,-1", "9,10,10"):
        assert cli(["track", str(clip), query, "--checkpoint", str(ckpt)]) == 2
        err = capsys.readouterr().err
        assert "is outside the video (5 frames, 64x48 px)" in err, err
    monkeypatch.setattr(track_cmd, "decode_good", real_decode)
    monkeypatch.chdir(tmp_path)
    assert cli(["track", str(clip), "0,10,10", "--checkpoint", str(ckpt)]) == 0
    assert (tmp_path / "outputs/track/clip/tracks.npz").is_file()
    capsys.readouterr()
    assert cli(["track", str(clip), "0,10,10", "--checkpoint", str(ckpt)]) == 0
    assert "outputs/track/clip holds an earlier run: writing outputs/track/clip-2" in capsys.readouterr().out
    assert (tmp_path / "outputs/track/clip-2/tracks.npz").is_file()
    assert cli(["track", str(clip), "0,10,10", "--checkpoint", str(ckpt), "--out", "outputs/track/clip"]) == 0
    assert "overwriting the earlier tracks in outputs/track/clip" in capsys.readouterr().out
