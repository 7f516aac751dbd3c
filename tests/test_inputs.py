"""One rule from user specs to typed inputs (`bootstap.data.core.inputs`), through every command that reads data."""

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from bootstap.data.core.inputs import Input, InputError, by_kind, classify, expand
from bootstap.data.store.shards import ShardClipSource
from bootstap.data.sources import RoundRobin, build_clip_source
from bootstap.data.core.types import ClipSampling
from media_files import pattern, ros2_rgb_stream, write_mp4, write_ros2

T = 4


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """videos/a.mp4, frames/ (6 PNGs), shards/real-000..001.tar, logs/run.mcap, an empty folder, a loop."""
    root = tmp_path_factory.mktemp("inputs")
    for sub in ("videos", "logs"):
        (root / sub).mkdir()
    write_mp4(root / "videos" / "a.mp4", [pattern(32, 48, i) for i in range(12)], fps=10)
    (root / "frames").mkdir()
    for i in range(6):
        cv2.imwrite(str(root / "frames" / f"{i:03d}.png"), pattern(32, 48, i))
    write_ros2(root / "logs" / "run.mcap", {"/cam/a": ros2_rgb_stream(12)})
    from bootstap.data.intake.ingest import main as ingest

    assert ingest([str(root / "videos" / "a.mp4"), "--out", str(root / "made"), "--clip-len", str(T),
                   "--clips-per-shard", "1", "--workers", "1"]) == 0
    (root / "shards").mkdir()
    made = sorted((root / "made").glob("*.tar"))[:2]
    for i, p in enumerate(made):
        os.replace(p, root / "shards" / f"real-{i:03d}.tar")
    (root / "empty").mkdir()
    (root / "loop").mkdir()
    os.symlink(root / "loop", root / "loop" / "again")
    return root


def kinds(inputs):
    return {i.kind for i in inputs}


def test_every_kind_of_spec(tree):
    assert classify([tree / "videos" / "a.mp4"]) == [Input("video", str(tree / "videos" / "a.mp4"))]
    assert classify([tree / "frames"]) == [Input("frames", str(tree / "frames"))]
    assert classify([tree / "logs" / "run.mcap"]) == [Input("mcap", str(tree / "logs" / "run.mcap"))]
    shards = [Input("shards", str(tree / "shards" / f"real-{i:03d}.tar")) for i in range(2)]
    assert classify([str(tree / "shards" / "real-{000..001}.tar")]) == shards  # brace pattern
    assert classify([str(tree / "shards" / "*.tar")]) == shards  # glob
    assert classify([tree / "shards"]) == shards  # a folder of shards is shards, not video
    everything = classify([tree])
    assert kinds(everything) == {"video", "frames", "shards", "mcap"}
    assert by_kind(everything)["frames"] == [str(tree / "frames")]
    assert expand(str(tree / "shards" / "real-{000..001}.tar")) == [s.path for s in shards]


def test_unknown_extension_is_sniffed(tree, tmp_path):
    (tmp_path / "log.bin").write_bytes((tree / "logs" / "run.mcap").read_bytes())
    (tmp_path / "shard.data").write_bytes((tree / "shards" / "real-000.tar").read_bytes())
    assert classify([tmp_path / "log.bin"])[0].kind == "mcap"
    assert classify([tmp_path / "shard.data"])[0].kind == "shards"


@pytest.mark.parametrize("spec, reason", [("nope.mp4", "does not exist"), ("nope-*.tar", "matches no file"),
                                          ("real-{005..006}.tar", "matches no file")])
def test_spec_matching_nothing_is_one_line(tree, spec, reason):
    with pytest.raises(InputError) as e:
        classify([str(tree / spec)], what="data.real")
    assert str(e.value) == f"data.real: {tree / spec} {reason}"
    assert "\n" not in str(e.value)


def test_empty_folder_and_symlink_loop(tree):
    with pytest.raises(InputError, match="is a folder with no video, image, tar, MCAP or bag file"):
        classify([tree / "empty"])
    with pytest.raises(InputError, match="is a folder with no video"):
        classify([tree / "loop"])  # the loop is not followed
    with pytest.raises(InputError, match="holds video, expected mcap"):
        classify([tree / "videos"], kinds=("mcap",))


def test_folder_of_shards_reaches_the_shard_source(tree):
    """Bug: a folder of tar shards went to the video reader ('.tar' in the name was the only test)."""
    source = build_clip_source([str(tree / "shards")], ClipSampling(length=T))
    assert isinstance(source, ShardClipSource)
    clip = next(iter(source))
    assert clip.frames.shape[0] == T


def test_mixed_inputs_round_robin_and_one_pass(tree):
    sampling = ClipSampling(length=T, random_start=False)
    src = build_clip_source([str(tree)], sampling, one_pass=True)
    assert isinstance(src, RoundRobin) and len(src.sources) == 3  # video+frames, shards, mcap
    clips = list(src)
    sources = {c.source.split(":")[0].rsplit("/", 1)[-1] for c in clips}
    assert len(clips) >= 3 and len(sources) >= 3
    again = [c.source for c in build_clip_source([str(tree)], sampling, one_pass=True)]
    assert again == [c.source for c in clips]


def test_train_validation_accepts_brace_shards_and_names_missing(tree):
    """Bug: `data.real=['shards/real-{000..001}.tar']` said the source 'does not exist'."""
    from bootstap.train.train_config import ConfigError, TrainConf, validate

    cfg = TrainConf()
    cfg.model.checkpoint = None  # the schema's '???' is filled by conf/model/small.yaml in a composed config
    cfg.optim.warmup_steps = 0
    cfg.data.real = [str(tree / "shards" / "real-{000..001}.tar")]
    validate(cfg)
    cfg.data.real = [str(tree / "shards" / "real-{007..008}.tar")]
    with pytest.raises(ConfigError, match=r"data.real: .*real-\{007..008\}.tar matches no file"):
        validate(cfg)


@pytest.mark.parametrize("spec", ["videos/a.mp4", "frames", "shards/real-{000..001}.tar", "shards", "logs/run.mcap"])
def test_every_spec_through_train_and_eval_unlabeled(tree, tmp_path, spec):
    """`bootstap train` takes two steps with real clips of each kind, and `eval-unlabeled` scores the same
    spec with the exported teacher (Hydra quoting as printed in the README)."""
    from bootstap.cli import main as cli

    path = str(tree / spec)
    run = tmp_path / "train"
    assert cli(["train", f"data.real=['{path}']", f"data.clip_len={T}", "data.syn_clip_len=4", "trainer.steps=2",
                "optim.warmup_steps=0", "data.batch_size=2", "data.num_queries=8", "model.random_init=true",
                "model.width=32", "model.depth=1", "model.num_heads=2", "model.lru_width=32", "model.image_size=[32,32]",
                "eval=none", "logging.tensorboard=false", f"hydra.run.dir={run}", "trainer.checkpoint_every=2"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r][-1] == 2
    assert all("real/loss" in r and "keep_rate" in r for r in rows if "loss" in r)  # the real stream was drawn
    out = tmp_path / "unlabeled"
    assert cli(["eval-unlabeled", f"data.real=['{path}']", f"data.clip_len={T}", "data.max_clips=1",
                "eval.num_queries=8", f"model.checkpoint={run / 'export' / 'teacher.pt'}", f"hydra.run.dir={out}",
                "device=cpu"]) == 0
    assert json.loads((out / "metrics.json").read_text())["num_clips"] == 1


def test_ingest_reports_what_it_does_not_take(tree, tmp_path, capsys):
    from bootstap.data.intake.ingest import main as ingest

    out = tmp_path / "out"
    code = ingest([str(tree / "videos"), str(tree / "frames"), str(tree / "nothing-*.mp4"), "--out", str(out),
                   "--clip-len", str(T), "--workers", "1"])
    assert code == 0
    out_text = capsys.readouterr()
    m = json.loads((out / "manifest.json").read_text())
    reasons = {Path(s["item"]).name: s["reason"] for s in m["skipped"]}
    assert "frames" not in reasons  # issue 16: an image folder is ingested as a stream, as training reads it
    frames = m["inputs"][str((tree / "frames").resolve())]
    assert frames["kind"] == "frames" and frames["status"] == "done" and frames["clips"] == 6 // T
    assert "nothing-*.mp4" in reasons
    assert m["total_clips"] > 0
    assert "nothing-*.mp4 matches no file" in out_text.err
    assert "skipped " + str(tree / "nothing-*.mp4") + ": no such file" in out_text.out  # reasons printed, not only in the manifest


def test_inspect_reads_the_same_kinds(tree, capsys):
    from bootstap.data.intake.inspect import main as inspect

    assert inspect([str(tree / "logs" / "run.mcap")]) == 0
    assert "/cam/a" in capsys.readouterr().out
    assert inspect([str(tree / "videos" / "a.mp4")]) == 0


def test_frames_folder_clip_is_decoded(tree):
    clip = next(iter(build_clip_source([str(tree / "frames")], ClipSampling(length=T, random_start=False))))
    assert clip.frames.shape == (T, 32, 48, 3)
    np.testing.assert_array_equal(clip.frames[0], pattern(32, 48, 0)[..., ::-1])  # written as BGR by cv2
