"""Before and after in one command: `bootstap eval` scores several checkpoints (eval.checkpoints) on a set
written by `bootstap label`, in one table with static and Lucas-Kanade beside them."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from bootstap.cli import main as cli
from bootstap.cli.eval_cmd import model_names
from bootstap.label.clips import FrameSize, read_clips
from bootstap.label.export import write_set
from bootstap.label.points import Point
from bootstap.label.session import Session
from media_files import write_mp4
from model import TAPNext
from model.checkpoint import export_checkpoint


@pytest.fixture(scope="module")
def labeled_set(tmp_path_factory) -> Path:
    """Two clips of a texture panning left 1 px per frame, 12 accepted points each on the true motion."""
    d = tmp_path_factory.mktemp("set")
    rng = np.random.default_rng(2)
    big = cv2.GaussianBlur(rng.random((64, 120, 3)).astype(np.float32), (0, 0), 1.5)
    big = np.clip((big - big.mean()) * 900 + 128, 0, 255).astype(np.uint8)
    video = write_mp4(d / "pan.mp4", [np.ascontiguousarray(big[:, t:t + 80]) for t in range(32)])
    clips, src = read_clips(str(video), None, 10, 2, FrameSize())
    s = Session.open(clips, {}, d / "pan.label.json", None, {**src.describe(), "checkpoints": [], "refine": []})
    for c in range(2):
        for i, (x, y) in enumerate(rng.uniform([20, 8], [70, 56], (12, 2))):
            p = Point.new(100 * c + i, 10, 0, x, y)
            p.track = np.stack([x - np.arange(10), np.full(10, y)], -1).astype(np.float32)
            p.accepted = True
            s.put(c, p)
    assert write_set(s, d / "pan.pkl") == {"videos": 2, "points": 24}
    return d / "pan.pkl"


@pytest.fixture(scope="module")
def two_checkpoints(tmp_path_factory) -> list[Path]:
    out = []
    for seed, run in ((0, "before"), (1, "after")):
        torch.manual_seed(seed)
        model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
        out.append(export_checkpoint(model, tmp_path_factory.mktemp(run) / "export" / "teacher.pt"))
    return out


def test_two_checkpoints_one_table_with_static_and_lk(labeled_set, two_checkpoints, tmp_path, capsys):
    a, b = two_checkpoints
    rc = cli(["eval", f"data.path={labeled_set}", f"eval.checkpoints=[{a},{b}]", "eval.baselines=[static,lk]",
              f"hydra.run.dir={tmp_path}", "device=cpu"])
    out = capsys.readouterr().out
    assert rc == 0, out
    table = out[out.index("method"):].splitlines()
    rows = {line.split()[0]: line.split() for line in table[2:6]}
    names = [f"{a.parent.parent.name}/export/teacher", f"{b.parent.parent.name}/export/teacher"]
    assert list(rows) == [*names, "static", "lk"] and out.count("method") == 1  # one table
    assert f"models: {names[0]} = {a}; {names[1]} = {b}" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert [v["checkpoint"] for v in m["models"].values()] == [str(a), str(b)] and m["checkpoint"] == str(a)
    assert m["average_jaccard"] == m["models"][names[0]]["average_jaccard"] and set(m["baselines"]) == {"static", "lk"}
    assert m["num_videos"] == 2 and m["models"][names[1]]["num_queries"] == 24
    assert float(rows["lk"][1]) > float(rows["static"][1]) + 20  # the labels follow the motion: LK finds it
    for name, row in rows.items():
        assert abs(float(row[1]) - 100 * (m["models"].get(name) or m["baselines"][name])["average_jaccard"]) < 0.051
    preds = np.load(tmp_path / "predictions.npz")
    assert list(preds["models"]) == names and preds["tracks_0000"].shape == preds["model1_tracks_0000"].shape


def test_one_checkpoint_keeps_the_old_layout(labeled_set, two_checkpoints, tmp_path, capsys):
    rc = cli(["eval", f"data.path={labeled_set}", f"model.checkpoint={two_checkpoints[0]}", f"hydra.run.dir={tmp_path}",
              "device=cpu", "eval.max_videos=1"])
    out = capsys.readouterr().out
    assert rc == 0 and "tapnext" in out and "models:" not in out
    assert list(json.loads((tmp_path / "metrics.json").read_text())["models"]) == ["tapnext"]


@pytest.mark.parametrize("overrides, match", [
    (["model.checkpoint=a.pt", "eval.checkpoints=[b.pt,c.pt]"], "eval.checkpoints and model.checkpoint are both set"),
    (["eval.checkpoints=[b.pt,b.pt]"], "eval.checkpoints must name each checkpoint once"),
])
def test_checkpoint_lists_that_cannot_work(labeled_set, tmp_path, capsys, overrides, match):
    rc = cli(["eval", f"data.path={labeled_set}", *overrides, f"hydra.run.dir={tmp_path}"])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and len([ln for ln in err.splitlines() if ln.strip()]) == 1


def test_model_names_are_short_and_unique():
    assert model_names(["bundled:ego-robust", "runs/mine/export/teacher.pt"]) == ["ego-robust", "teacher"]
    assert model_names(["runs/a/export/teacher.pt", "runs/b/export/teacher.pt"]) == ["a/export/teacher",
                                                                                     "b/export/teacher"]
    assert model_names(["x/static.pt", "y/lk.pt"], {"static"}) == ["static (model)", "lk"]
