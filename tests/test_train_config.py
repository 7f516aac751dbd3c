"""The trainer's typed config: every shipped group composes, typos and bad combinations fail."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from train_runs import CONF

from bootstap.train.train_config import ConfigError, register, validate

register()


def composed(overrides=(), name="train"):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name=name, overrides=list(overrides))


def typed(overrides=(), name="train"):
    return OmegaConf.to_object(composed(overrides, name))


def group_options():
    for group in sorted(p.name for p in CONF.iterdir() if p.is_dir() and p.name != "hydra"):
        for f in sorted((CONF / group).glob("*.yaml")):
            yield group, f.stem


# presets that take their data paths as arguments (no default paths outside the repository)
NEEDS = {("data", "real_videos"): ["data.real=[video.mp4]"], ("experiment", "finetune_real"): ["data.real=[video.mp4]"],
         ("model", "tapnext_b"): ["model.checkpoint=tapnext_ckpt.npz"]}


@pytest.mark.parametrize("group,option", list(group_options()))
def test_every_group_option_composes(group, option):
    cfg = typed([f"{group}={option}", *NEEDS.get((group, option), [])])
    assert cfg.mode == "finetune"


def test_pretrain_config_composes():
    cfg = typed(name="pretrain")
    assert cfg.mode == "pretrain" and cfg.data.real_ratio == 0.0


@pytest.mark.parametrize("override", ["optim.lrr=1e-3", "data.batchsize=4", "trainer.stepz=3"])
def test_misspelt_key_fails(override):
    with pytest.raises(ConfigCompositionException, match=override.split("=")[0].split(".")[-1]):
        composed([override])


def test_wrong_type_fails():
    with pytest.raises(ConfigCompositionException, match="lr"):
        composed(["optim.lr=fast"])


def test_cross_field_checks_say_what_to_change(tmp_path):
    cfg = typed(["data.batch_size=3"])
    with pytest.raises(ConfigError, match="data.batch_size=3 is not divisible by the world size 2"):
        validate(cfg, world_size=2)
    cfg = typed([f"data.real=[{tmp_path / 'nope.mp4'}]"])
    with pytest.raises(ConfigError, match="nope.mp4.*does not exist"):
        validate(cfg)
    cfg = typed(["data.num_queries=300", "+data.generator.num_points=64"])
    with pytest.raises(ConfigError, match="num_queries=300 exceeds the generator's num_points=64"):
        validate(cfg)
    with pytest.raises(ValueError, match="crop_area"):
        typed(["augment.crop_area=[0.9,0.2]"])
    with pytest.raises(ConfigError, match="data.num_workers must be >= 0, got -1"):
        validate(typed(["data.num_workers=-1"]))
    with pytest.raises(ConfigError, match="trainer.tbptt_window must be 0 .* or >= 2 frames, got 1"):
        validate(typed(["trainer.tbptt_window=1"]))


def test_trainer_compile_takes_auto_true_false_and_names_a_bad_value():
    from bootstap.train.train_config import compile_setting

    assert [compile_setting(typed([f"trainer.compile={v}"]).trainer.compile) for v in ("auto", "true", "false")] == \
        ["auto", True, False]
    assert compile_setting(typed([]).trainer.compile) == "auto"
    with pytest.raises(ConfigError, match="trainer.compile must be auto, true or false, got 'sometimes'"):
        validate(typed(["trainer.compile=sometimes"]))
