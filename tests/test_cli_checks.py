"""What a new user meets first: short runs, typos, presets without paths, --help, and no stray run folders."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from bootstap.cli import main as cli
from bootstap.cli.overrides import check_overrides, OverrideError, unknown_keys
from bootstap.train.run.warmup_fit import fit_warmup, set_on_command_line

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def captured_train(monkeypatch):
    """`bootstap train` in-process up to the loop: the typed config the loop would get, and nothing trained."""
    seen = {}

    def fake_train(cfg, run_dir, text):
        seen.update(cfg=cfg, run_dir=run_dir)

    monkeypatch.setattr("bootstap.train.run.loop.train", fake_train)
    return seen


# ----------------------------------------------------------------------------- 1. warm-up
def test_an_inherited_warmup_is_shortened_with_one_warning(tmp_path, captured_train, capsys):
    run = tmp_path / "run"
    assert cli(["train", "trainer.steps=5", f"hydra.run.dir={run}"]) == 0
    assert captured_train["cfg"].optim.warmup_steps == 1  # conf/optim/adamw.yaml says 5
    out = capsys.readouterr()
    lines = [line for line in (out.out + out.err).splitlines() if "warmup_steps" in line]
    assert len(lines) == 1 and "warming up for 1 step instead" in lines[0], lines
    assert yaml.safe_load((run / "config.yaml").read_text())["optim"]["warmup_steps"] == 1  # what ran


def test_an_explicit_impossible_warmup_still_fails(tmp_path, captured_train, capsys):
    run = tmp_path / "run"
    assert cli(["train", "trainer.steps=5", "optim.warmup_steps=5", f"hydra.run.dir={run}"]) == 2
    assert "bootstap train: error: optim.warmup_steps=5 must be below trainer.steps=5" in capsys.readouterr().err
    assert not run.exists() and "cfg" not in captured_train


@pytest.mark.parametrize("overrides,explicit", [
    (["optim.warmup_steps=3"], True), (["+optim.warmup_steps=3"], True), (["++optim.warmup_steps=3"], True),
    (["trainer.steps=3", "optim.lr=1e-3"], False), ([], False)])
def test_explicit_warmup_means_the_command_line(overrides, explicit):
    assert set_on_command_line(overrides) is explicit


def test_fit_warmup_leaves_fitting_and_explicit_values_alone():
    from bootstap.train.train_config import TrainConf

    cfg = TrainConf()
    cfg.trainer.steps, cfg.optim.warmup_steps = 100, 5
    assert fit_warmup(cfg, explicit=False) is None and cfg.optim.warmup_steps == 5
    cfg.trainer.steps = 2
    assert fit_warmup(cfg, explicit=True) is None and cfg.optim.warmup_steps == 5
    assert "trainer.steps=2" in fit_warmup(cfg, explicit=False) and cfg.optim.warmup_steps == 0


# ----------------------------------------------------------------------------- 2. unknown keys
@pytest.mark.parametrize("prefix", ["", "+", "++"])
@pytest.mark.parametrize("command,key,hint", [
    ("train", "optim.lrr", "optim.lr"), ("pretrain", "trainer.stepz", "trainer.steps"),
    ("train", "data.generator_", "data.generator"), ("eval", "eval.quer_mode", "eval.query_mode"),
    ("eval-unlabeled", "view.kindd", "view.kind")])
def test_unknown_keys_fail_with_or_without_plus(tmp_path, capsys, prefix, command, key, hint):
    run = tmp_path / "run"
    assert cli([command, f"{prefix}{key}=1", f"hydra.run.dir={run}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"bootstap {command}: error: {key} is not a config key; did you mean {hint}?"
    assert not run.exists()


def test_free_form_sections_still_take_new_keys():
    check_overrides("train", ["+data.generator.num_points=64", "data.curriculum=[]", "hydra.run.dir=x"])
    with pytest.raises(OverrideError, match="dataa is neither a config group nor a key; did you mean data"):
        check_overrides("train", ["dataa=default"])


def test_a_misspelt_group_option_lists_the_real_choices_only(capsys):
    assert cli(["train", "data=real_video"]) == 2
    err = capsys.readouterr().err
    assert "did you mean real_videos?" in err and "choices: default, real_videos" in err and "schema" not in err


def test_unknown_keys_in_a_composed_config_are_found():
    from hydra import compose, initialize_config_dir
    from omegaconf import open_dict

    from bootstap.train.train_config import register

    register()
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["+data.generator.num_points=64"])
    assert unknown_keys(cfg) == []
    with open_dict(cfg.optim):  # what `+optim.lrr=1` does
        cfg.optim.lrr = 1.0
    assert unknown_keys(cfg) == ["optim.lrr is not a config key; did you mean optim.lr?"]


def test_a_config_that_fails_validation_leaves_no_run_folder(tmp_path, monkeypatch, captured_train, capsys):
    monkeypatch.chdir(tmp_path)  # the default run folder: outputs/train/<time>/
    assert cli(["train", f"data.real=[{tmp_path / 'nope.mp4'}]"]) == 2
    assert re.search("nope.mp4.*does not exist", capsys.readouterr().err)
    monkeypatch.setenv("WORLD_SIZE", "2")  # as torchrun sets it: checked before any process group exists
    assert cli(["train", "data.batch_size=3"]) == 2
    assert "data.batch_size=3 is not divisible by the world size 2" in capsys.readouterr().err
    monkeypatch.delenv("WORLD_SIZE")
    assert not (tmp_path / "outputs").exists()
    resumed = tmp_path / "resume"  # a run folder with a run in it is never removed
    (resumed / "checkpoints").mkdir(parents=True)
    assert cli(["train", "data.real_ratio=2", f"hydra.run.dir={resumed}"]) == 2
    assert (resumed / "checkpoints").is_dir()


# ----------------------------------------------------------------------------- 3. paths
def test_a_preset_without_paths_names_the_key_to_set(captured_train, tmp_path, capsys):
    for overrides, key in ((["data=real_videos"], "data.real"), (["experiment=finetune_real"], "data.real"),
                           (["model=tapnext_b"], "model.checkpoint")):
        assert cli(["train", *overrides, f"hydra.run.dir={tmp_path / 'run'}"]) == 2
        msg = capsys.readouterr().err.strip()
        assert msg.startswith(f"bootstap train: error: {key} is required") and "\n" not in msg, msg
    assert not (tmp_path / "run").exists()


def test_a_run_leaves_the_root_logger_as_it_found_it(tmp_path, capsys):
    """In one process, after a run (done, or refused with its folder removed) the root logger has the
    handlers and level it had before: a later record went to the finished run's app.log, recreated
    even where that folder had been removed (FileNotFoundError from a logging call in a later test)."""
    import logging

    root = logging.getLogger()
    before = (list(root.handlers), root.level)
    assert cli(["train", "data=real_videos", f"hydra.run.dir={tmp_path / 'refused'}"]) == 2
    assert cli(["train", "experiment=debug", "eval=none", "trainer.steps=1", f"hydra.run.dir={tmp_path / 'ran'}"]) == 0
    assert (list(root.handlers), root.level) == before
    assert not (tmp_path / "refused").exists()
    logging.getLogger("bootstap").warning("after the runs")
    assert "after the runs" not in (tmp_path / "ran" / "app.log").read_text()


OUTSIDE = re.compile(r"(?:^|[\s'\"=\[(,`])((?:\.\./|~/|/(?:work|tmp|root|home|Users)/)\S*|\S*shared/data\S*)")
PATHLIKE = re.compile(r"\.(?:mp4|mov|mkv|npz|pt|pth|pkl|mcap|tar|json|png|jpg)$")


def _values(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _values(v)
    elif isinstance(node, list):
        for v in node:
            yield from _values(v)
    elif isinstance(node, str):
        yield node


def test_project_files_refer_to_nothing_outside_the_repository():
    """No path leaves the repository (.., ~, this machine's folders); every file a config names ships in it."""
    files = sorted((REPO / "conf").rglob("*.yaml")) + [REPO / "README.md"]
    for path in files:
        for n, line in enumerate(path.read_text().splitlines(), 1):
            hit = OUTSIDE.search(line)
            assert hit is None, f"{path.relative_to(REPO)}:{n} refers outside the repository: {hit.group(1)}"
    for path in sorted((REPO / "conf").rglob("*.yaml")):
        for value in _values(yaml.safe_load(path.read_text())):
            if PATHLIKE.search(value) and "${" not in value:
                assert (REPO / value).is_file(), f"{path.relative_to(REPO)}: {value} is not in the repository"


# ----------------------------------------------------------------------------- 6. --help
@pytest.mark.parametrize("command,keys", [
    ("train", ["trainer.steps=20", "optim.lr=0.0001", "data.real=[]", "trainer.threads=0"]),
    ("pretrain", ["trainer.steps=2000", "data.synthetic=generator"]),
    ("eval", ["data.path=???", "eval.query_mode=first"]),
    ("eval-unlabeled", ["data.real=???", "view.kind=drift"])])
def test_help_names_groups_choices_keys_and_examples(command, keys, capsys):
    try:
        rc = cli([command, "--help"])
    except SystemExit as e:
        rc = e.code
    assert rc == 0
    out = capsys.readouterr().out
    assert out.startswith(f"bootstap {command}: ") and "Examples:" in out
    assert f"\n  bootstap {command} " in out and "schema" not in out and "powered by Hydra" not in out.lower()
    for key in keys:
        assert f"  {key} " in out, key
    key_lines = out.split("== Keys people change most")[1].split("Examples:")[0].strip().splitlines()[1:]
    assert len([line for line in key_lines if line.strip()]) == 10
    if command in ("train", "pretrain"):
        assert "  data          default*, real_videos\n" in out
        assert "debug, default*, finetune_ego, finetune_real" in out


def test_help_with_an_override_that_does_not_compose_is_one_line(capsys):
    from bootstap.cli import train_cmd  # past the CLI's own override check, as a Python caller would be

    for overrides, says in ((["model=nope"], "Could not find 'model/nope'"), (["optim.lr=[1,"], "no viable alternative")):
        assert train_cmd.main([*overrides, "--help"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("bootstap train: error: ") and says in err and "\n" not in err, err


def _readme_hydra_lines():
    import shlex

    text = (REPO / "README.md").read_text()
    lines = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #")[0].strip().replace("torchrun --nproc_per_node=8 -m bootstap.cli ", "bootstap ")
            words = shlex.split(line)
            if len(words) > 1 and words[0] == "bootstap" and words[1] in ("train", "pretrain", "eval", "eval-unlabeled"):
                lines.append(words[1:])
    return lines


@pytest.mark.parametrize("words", _readme_hydra_lines(), ids=lambda w: " ".join(w)[:60])
def test_readme_hydra_examples_compose_as_printed(words, capsys):
    """Every Hydra command line in the README passes the override checks and composes (`--cfg job`)."""
    # the SLURM lines: no submitit plugin here, so its launcher group and keys cannot compose
    args, skip = [], False
    for w in words:
        if skip:
            skip = False
        elif w in ("--cfg", "-p"):  # the line's own inspection flags: replaced by `--cfg job` below
            skip = True
        elif w != "-m" and not w.startswith(("hydra/launcher=", "hydra.launcher.")):
            args.append(w)
    try:
        rc = cli([*args, "--cfg", "job"])
    except SystemExit as e:
        rc = e.code
    assert rc in (0, None), capsys.readouterr().err


def test_readme_set_up_is_two_commands_with_the_cpu_install_as_a_note():
    text = (REPO / "README.md").read_text()
    setup = text.split("## Set-up on a fresh machine")[1].split("\n## ")[0]
    assert re.findall(r"```bash\n(.*?)```", setup, re.S) == ["pip install -e . && bootstap train\n",
                                                             "pip install -e '.[test]' && python -m pytest\n"]
    assert "--index-url https://download.pytorch.org/whl/cpu" in setup and "minutes" in setup


def test_ci_runs_the_readme_test_command_in_a_new_environment():
    """CI on the machine's own Python passed with scipy installed by hand; a new environment cannot."""
    ci = (REPO / ".ci" / "run").read_text()
    assert "python3 -m venv" in ci and "--system-site-packages" not in ci
    assert re.search(r"mktemp -d", ci) and 'source "$venv/bin/activate"' in ci
    activate, test = ci.index('source "$venv/bin/activate"'), ci.index("pip install -e '.[test]' && python -m pytest")
    assert activate < test  # the README's own line, with the new environment's pip and python


# ----------------------------------------------------------------------------- 4. a group on the command line
PRESETS = sorted(p.stem for p in (REPO / "conf" / "experiment").glob("*.yaml"))


@pytest.mark.parametrize("app", ["train", "pretrain"])
@pytest.mark.parametrize("preset", PRESETS)
def test_eval_none_on_the_command_line_wins_over_every_preset(app, preset):
    """A preset that wrote eval keys merged them over the group chosen on the command line: eval=none still
    evaluated every 50 steps. Presets now select their eval group option, which the command line replaces."""
    from hydra import compose, initialize_config_dir

    from bootstap.train.train_config import register

    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        chosen = compose(app, [f"experiment={preset}", "eval=none"])
        preset_eval = compose(app, [f"experiment={preset}"])
    assert (chosen.eval.every, chosen.eval.labeled, chosen.eval.unlabeled_clips) == (0, None, 0)
    text = (REPO / "conf" / "experiment" / f"{preset}.yaml").read_text()
    assert not re.search(r"^eval:", text, re.M), f"{preset}.yaml writes eval keys; select an eval option instead"
    if re.search(r"override /eval: ", text):  # the preset's own choice is kept when nothing is chosen
        assert preset_eval.eval.labeled == "generator"


def test_a_preset_run_with_eval_none_evaluates_nothing(tmp_path):
    from train_runs import run_cli

    r = run_cli(["train", "experiment=finetune_ego", "eval=none", "trainer.steps=2",
                 "eval.every=1", "data.batch_size=2", "data.clip_len=4", "data.syn_clip_len=4", "logging.log_every=1",
                 f"hydra.run.dir={tmp_path / 'run'}"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "step 2/2" in r.stdout + r.stderr and "eval step" not in r.stdout + r.stderr


def test_the_main_job_scores_the_bundled_model_on_its_own_domain(captured_train, tmp_path):
    """The first run evaluated the camera-motion model on sprite clips (AJ 4.3 against static 2.9): it now
    scores it on the generator's camera-only clips, with static and Lucas-Kanade beside it."""
    assert cli(["train", f"hydra.run.dir={tmp_path / 'run'}"]) == 0
    e = captured_train["cfg"].eval
    assert e.labeled == "generator" and e.generator["num_layers"] == 0 and e.baselines == ["static", "lk"]
