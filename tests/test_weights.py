"""The checkpoints that ship in model/weights/ (the embedded defaults)."""

import pytest
import torch

from model.checkpoint import load_checkpoint
from model.weights import (DEFAULT, EGO_ADAPTED, EGO_LONG, EGO_ROBUST, EGO_SMALL, SMALL_CONFIG, SMALL_FINETUNED,
                           SMALL_SYNTHETIC, load_model)


@pytest.mark.parametrize("path", [SMALL_SYNTHETIC, SMALL_FINETUNED, EGO_SMALL, EGO_ROBUST, EGO_LONG, EGO_ADAPTED],
                         ids=lambda p: p.name)
def test_bundled_checkpoint_loads_with_the_documented_size(path):
    if not path.is_file():
        pytest.skip(f"{path} is not in this checkout")
    assert path.stat().st_size < 11e6  # the issue's ~10 MB budget
    m = load_checkpoint(path)
    assert m.config == SMALL_CONFIG
    assert sum(p.numel() for p in m.parameters()) == 2_485_249
    video = torch.zeros(1, 3, 64, 64, 3)
    qp = torch.tensor([[[0.0, 10.0, 20.0], [1.0, 40.5, 33.0]]])
    with torch.no_grad():
        tracks, _, vis, _ = m.eval()(video, qp)
    assert torch.isfinite(tracks).all() and torch.isfinite(vis).all()


def test_finetuned_checkpoint_is_a_finetune_of_the_default():
    if not (SMALL_SYNTHETIC.is_file() and SMALL_FINETUNED.is_file()):
        pytest.skip("bundled checkpoints are not in this checkout")
    a, b = load_checkpoint(SMALL_SYNTHETIC).state_dict(), load_checkpoint(SMALL_FINETUNED).state_dict()
    assert a.keys() == b.keys()
    rel = [float((a[k] - b[k]).norm() / a[k].norm().clamp_min(1e-12)) for k in a if a[k].is_floating_point()]
    assert 0 < max(rel) < 0.5  # moved, but close to its initialisation (100 steps at lr 2e-4)


@pytest.mark.parametrize("init, tuned", [(SMALL_SYNTHETIC, SMALL_FINETUNED), (EGO_SMALL, EGO_ADAPTED),
                                         (EGO_SMALL, EGO_ROBUST), (EGO_ROBUST, EGO_LONG)],
                         ids=["small", "ego-adapted", "ego-robust", "ego-long"])
def test_each_finetune_is_close_to_its_start(init, tuned):
    if not (init.is_file() and tuned.is_file()):
        pytest.skip("bundled checkpoints are not in this checkout")
    a, b = load_checkpoint(init).state_dict(), load_checkpoint(tuned).state_dict()
    rel = [float((a[k] - b[k]).norm() / a[k].norm().clamp_min(1e-12)) for k in a if a[k].is_floating_point()]
    assert 0 < max(rel) < 0.5


def test_the_default_is_the_long_footage_model():
    if not DEFAULT.is_file():
        pytest.skip(f"{DEFAULT} is not in this checkout")
    assert DEFAULT == EGO_LONG
    _, source = load_model()
    assert source == str(DEFAULT)
    assert not (DEFAULT.parent / "ego-small-finetuned.pt").exists()  # replaced by ego-small-adapted.pt
