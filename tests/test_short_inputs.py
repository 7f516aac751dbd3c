"""A recording too short for a clip costs exactly itself: one line naming it, the good inputs still train."""

import json

from media_files import pattern, ros2_rgb_stream, write_mp4, write_ros2
from train_runs import run_cli

TINY = ["trainer.steps=2", "optim.warmup_steps=0", "data.batch_size=2", "data.num_queries=8", "data.clip_len=6",
        "data.syn_clip_len=4", "model.random_init=true", "model.width=32", "model.depth=1", "model.num_heads=2",
        "model.lru_width=32", "model.image_size=[32,32]", "eval=none", "logging.tensorboard=false",
        "trainer.threads=1"]


def train(*args, run):
    return run_cli(["train", *TINY, f"hydra.run.dir={run}", *args], run.parent)


def test_short_mcap_alone_is_one_line_with_the_fix(tmp_path):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": ros2_rgb_stream(4), "/cam/b": ros2_rgb_stream(3)})
    res = train(f"data.real=[{log}]", run=tmp_path / "run")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = [x for x in res.stderr.splitlines() if x.startswith("bootstap train:")]
    assert len(lines) == 1, res.stderr
    line = lines[0]
    for part in (str(log), "/cam/a (too short: 4 frames", "/cam/b (too short: 3 frames", "data.clip_len", "pad_short"):
        assert part in line
    out = res.stdout + res.stderr
    assert out.count("skipped " + str(log) + ":/cam/a") == 1  # said once, not twice
    assert "has no usable stream of its own" not in out  # one process: no reader fallback


def test_short_mcap_beside_a_good_video_trains_on_the_video(tmp_path):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": ros2_rgb_stream(4)})
    video = write_mp4(tmp_path / "good.mp4", [pattern(32, 48, i) for i in range(12)], fps=10)
    run = tmp_path / "run"
    res = train(f"data.real=[{log},{video}]", run=run)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert max(r["step"] for r in rows if "loss" in r) == 2
    said = res.stdout + res.stderr
    assert said.count(f"no clip from no usable stream among 1 in {log}") == 1 and "training on the other inputs" in said
