"""The runs and held-out sets of the camera-conditions experiment (scripts/camera_experiment.py): every run is
a `bootstap` command line, named; the sets are make_real_texture_set.py arguments."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.evaluation.conditions import NUISANCES  # noqa: E402

TRAIN_SIDE = ["cat.mp4", "pillow.mp4", "paragliding-launch.mp4"]
HELD_OUT = ["backpack.mp4", "apple.mp4"]
OUT = REPO / "outputs" / "camera"
SETS = {  # name: make_real_texture_set.py arguments
    "clean": ["--nuisance", "clean"],
    "clean_2x": ["--nuisance", "clean", "--motion-scale", "2"],
    "blur": ["--nuisance", "blur"],
    "noise": ["--nuisance", "noise"],
    "jpeg": ["--nuisance", "jpeg"],
    "drift": ["--nuisance", "drift"],
    "all": ["--nuisance", "all"],
    "all_2x": ["--nuisance", "all", "--motion-scale", "2"],
    "clean_96": ["--nuisance", "clean", "--motion-scale", "0.5", "--length", "96"],
}
# sets for choosing an inference setting, made from the training side's textures (another seed), so that no choice
# is made on the held-out sets it is scored on: name -> (seed, make_real_texture_set.py arguments)
TUNE_SETS = {"tune_96": (7000, SETS["clean_96"])}
STEPS = 250
SELF_FRAMES = OUT / "logs" / "ego_all_frames" / "*"  # the target log's frames, one folder per camera topic


def _nuisance_overrides(n: dict) -> list[str]:
    """data.syn_nuisance = the conditions n (NuisanceConfig's fields, drift nested), as command-line overrides."""
    out = [f"data.syn_nuisance.{k}={_yaml(v)}" for k, v in n.items() if k != "drift"]
    return out + [f"data.syn_nuisance.drift.{k}={_yaml(v)}" for k, v in n.get("drift", {}).items()]


def _target_overrides() -> list[str]:
    """data.syn_nuisance = the target domain's conditions (the oracle's labeled clips)."""
    return _nuisance_overrides(dataclasses.asdict(NUISANCES["all"]))


def _robust_overrides() -> list[str]:
    """data.syn_nuisance = the robust model's pretraining conditions (conf/experiment/pretrain_robust.yaml): the
    synthetic stream of an adaptation from the default model is the domain it was pretrained on."""
    from omegaconf import OmegaConf

    conf = OmegaConf.load(REPO / "conf" / "experiment" / "pretrain_robust.yaml")
    return _nuisance_overrides(OmegaConf.to_container(conf.data.syn_nuisance))


def _yaml(v) -> str:
    if isinstance(v, (tuple, list)):
        return "[" + ",".join(str(x) for x in v) + "]"
    return str(v).lower() if isinstance(v, bool) else str(v)


def _adapt(log: str, *extra: str, steps: int = STEPS, eval_every: int = 50,
           checkpoint: str = "bundled:ego-small") -> list[str]:
    logs = OUT / "logs"
    return ["train", "experiment=finetune_ego", f"model.checkpoint={checkpoint}", "augment=camera",
            f"data.real=[{logs / log}]", f"data.audit=[{logs / log}.truth.npz]", f"trainer.steps={steps}",
            f"eval.every={eval_every}", f"eval.labeled={OUT / 'sets' / 'all.pkl'}", "eval.num_videos=6", *extra]


REFINE = ("pseudo_label.refine.kind=zncc", "pseudo_label.cycle_filter=false", "pseudo_label.frame_min_score=0.7",
          "pseudo_label.track_min_score=0.7")


REFINE_FB = ("pseudo_label.refine.kind=zncc", "pseudo_label.cycle_filter=false", "pseudo_label.fb_max=4",
             "data.audit_clips=8")


# long_mix's kinds of clip, (frames, motion scale): the training motion, twice it, 96 frames at half it, ...
MIX = [(24, 1.0), (24, 2.0), (96, 0.5), (24, 1.0), (24, 2.0), (96, 1.0)]


def _alternated(tex: str, checkpoint: str, steps: int, lr: str, kinds: list[tuple[int, float]]) -> list[str]:
    """pretrain_long from `checkpoint`, its clips switching kind every 20 steps (5 warm-up steps, cosine)."""
    stages = ", ".join(f"{{until: {20 * (i + 1)}, length: {n}, motion_scale: {m}}}" for i, (n, m) in enumerate(kinds))
    return ["pretrain", "experiment=pretrain_long", "data.synthetic=realtex", f"data.texture_videos={tex}", checkpoint,
            f"trainer.steps={steps}", f"optim.lr={lr}", "optim.warmup_steps=5", f"data.curriculum=[{stages}]"]


def _oracle(tex: str, steps: int, *extra: str, eval_every: int = 50) -> list[str]:
    return ["pretrain", "model.checkpoint=bundled:ego-small", "model.random_init=false", "data.synthetic=realtex",
            f"data.texture_videos={tex}", "data.batch_size=4", "data.num_queries=32", "data.clip_len=16",
            "+data.generator={num_layers: 0, camera_tilt: 0.08, blur_samples: 3, motion_blur: true}",
            *_target_overrides(), "optim.lr=1e-4", "optim.warmup_steps=10", f"trainer.steps={steps}",
            "trainer.checkpoint_every=50", f"eval.every={eval_every}", f"eval.labeled={OUT / 'sets' / 'all.pkl'}",
            "eval.num_videos=6", *extra]


def runs(videos: Path) -> dict[str, list[str]]:
    tex = "[" + ",".join(str(videos / v) for v in TRAIN_SIDE) + "]"
    return {
        # §2: the robust model (conf/experiment/pretrain_robust.yaml)
        "robust": ["pretrain", "experiment=pretrain_robust", "data.synthetic=realtex", f"data.texture_videos={tex}",
                   f"eval.labeled={OUT / 'sets' / 'all.pkl'}", "eval.num_videos=8"],
        # issue 30: ego-robust on 96-192-frame camera paths, back-propagated in windows (conf/experiment/pretrain_long.yaml)
        "long": ["pretrain", "experiment=pretrain_long", "data.synthetic=realtex", f"data.texture_videos={tex}"],
        # 'long' lost 1-2 AJ on the 24-frame clips at twice the motion: 100 steps more from it, mostly those clips
        "long_fast": ["pretrain", "experiment=pretrain_long", "data.synthetic=realtex", f"data.texture_videos={tex}",
                      f"model.checkpoint={OUT / 'runs' / 'long' / 'export' / 'teacher.pt'}", "trainer.steps=100",
                      "optim.lr=5e-5", "optim.warmup_steps=5",
                      "data.curriculum=[{until: 30, length: 24, motion_scale: 2.0}, {until: 50, length: 96, "
                      "motion_scale: 1.0}, {until: 80, length: 24, motion_scale: 2.0}, {until: 100, length: 24, "
                      "motion_scale: 1.0}]"],
        # 'long_fast' won back the fast clips but lost 1.3 AJ under all nuisances: from 'long' again, the three
        # kinds of clip alternated every 20 steps at half the rate, so no kind is forgotten between stages
        "long_mix": _alternated(tex, f"model.checkpoint={OUT / 'runs' / 'long' / 'export' / 'teacher.pt'}", 240,
                                "5e-5", MIX * 2),
        # session 15: on a still clip (one frame repeated) ego-long's points drift (0.5 model px by frame 8, 3.8 by
        # frame 98): every training clip moves. long_mix's kinds of clip with still and slow ones (x0, x0.25)
        # among them, from ego-long, every 20 steps
        "long_still": _alternated(tex, "model.checkpoint=bundled:ego-long", 240, "5e-5",
                                  [(24, 1.0), (24, 0.0), (24, 2.0), (96, 0.5), (24, 0.25), (96, 1.0)] * 2),
        # session 16: is long_mix's gain on 96 frames still rising? Its alternation from ego-long (= long_mix) for
        # twice its steps more, and the same at twice the learning rate
        "long_mix2": _alternated(tex, "model.checkpoint=bundled:ego-long", 480, "5e-5", MIX * 4),
        "long_mix2_hi": _alternated(tex, "model.checkpoint=bundled:ego-long", 480, "1e-4", MIX * 4),
        # §3: the adaptation test from ego-small
        "adapt": _adapt("ego_all.mcap"),
        "adapt_s1": _adapt("ego_all.mcap", "trainer.seed=1", "data.seed=1"),
        "adapt_clean_logs": _adapt("ego_clean.mcap"),
        # the same synthetic stream and schedule with no real stream at all (so `bootstap pretrain`)
        "no_real": ["pretrain", *_adapt("ego_all.mcap", "data.real_ratio=0.0", "model.random_init=false")[1:]],
        "no_ema": _adapt("ego_all.mcap", "ema.momentum=1.0", "ema.final_momentum=1.0"),
        "no_photometric": _adapt("ego_all.mcap", "augment=default"),
        "no_cycle": _adapt("ego_all.mcap", "pseudo_label.cycle_filter=false"),
        # issue 29: the teacher's tracks refined on the clean full-resolution frames (model.refine), the
        # network's cycle filter off (it dropped 3 of 4 refined tracks that were as good as the kept ones: audit)
        # and the match-score filter in its place
        "adapt_refine": _adapt("ego_all.mcap", *REFINE),
        "adapt_refine_s1": _adapt("ego_all.mcap", *REFINE, "trainer.seed=1", "data.seed=1"),
        "no_score_filter": _adapt("ego_all.mcap", *REFINE, "pseudo_label.score_filter=false"),
        "no_photometric_refine": _adapt("ego_all.mcap", *REFINE, "augment=default"),
        # the forward-backward check at full resolution in the filter (pseudo_label.fb_max; thresholds 0.5), 8 audit clips
        "adapt_refine_fb": _adapt("ego_all.mcap", *REFINE_FB),
        "adapt_refine_fb_s1": _adapt("ego_all.mcap", *REFINE_FB, "trainer.seed=1", "data.seed=1"),
        # the refined recipe trained as long as the ceiling (oracle_long), to compare at equal steps
        "adapt_refine_long": _adapt("ego_all.mcap", *REFINE, steps=4 * STEPS, eval_every=100),
        "adapt_refine_long_s1": _adapt("ego_all.mcap", *REFINE, "trainer.seed=1", "data.seed=1", steps=4 * STEPS,
                                       eval_every=100),
        # the ablations as long as the refined recipe, to compare at equal steps (session 13; run from a frozen copy
        # of commit ef6021d, the code adapt_refine_long ran with, where these three lines were added)
        "no_score_filter_long": _adapt("ego_all.mcap", *REFINE, "pseudo_label.score_filter=false", steps=4 * STEPS,
                                       eval_every=100),
        "no_photometric_refine_long": _adapt("ego_all.mcap", *REFINE, "augment=default", steps=4 * STEPS,
                                             eval_every=100),
        "no_real_long": ["pretrain", *_adapt("ego_all.mcap", "data.real_ratio=0.0", "model.random_init=false",
                                             steps=4 * STEPS, eval_every=100)[1:]],
        # issue 29, session 14: the refined recipe as today's code runs it (frames smoothed before matching,
        # RefineConfig.smooth) with the learned verifier as the keep rule and the label's confidence
        "adapt_verifier_long": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled", steps=4 * STEPS,
                                      eval_every=100),
        "adapt_verifier_long_s1": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled", "trainer.seed=1",
                                         "data.seed=1", steps=4 * STEPS, eval_every=100),
        # its ablation on the same code: no keep rule at all (neither the verifier nor the score filter)
        "no_filter_long": _adapt("ego_all.mcap", *REFINE, "pseudo_label.score_filter=false", steps=4 * STEPS,
                                 eval_every=100),
        # session 15: the photometric student views' ablation of that recipe on the same code (the camera
        # nuisances off in the student's augmentation)
        "no_photometric_verifier_long": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled",
                                               "augment=default", steps=4 * STEPS, eval_every=100),
        # session 15 probes (250 steps): the recipe's real clips are half of each batch and its synthetic half is
        # the procedural pretraining domain, where the oracle's whole batch is real textures. r1: every clip real;
        # selfwarp: the synthetic half made of the target footage's own frames under known camera motion
        "adapt_verifier_r1": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled", "data.real_ratio=1.0"),
        "adapt_verifier_selfwarp": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled",
                                          "data.synthetic=realtex",
                                          f"data.texture_videos=[{SELF_FRAMES}]"),
        # selfwarp gave +0.4 on the target set at 250 steps over adapt_refine: as long as the ceiling, 2 seeds
        "adapt_verifier_selfwarp_long": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled",
                                               "data.synthetic=realtex", f"data.texture_videos=[{SELF_FRAMES}]",
                                               steps=4 * STEPS, eval_every=100),
        "adapt_verifier_selfwarp_long_s1": _adapt("ego_all.mcap", *REFINE, "pseudo_label.verifier=bundled",
                                                  "data.synthetic=realtex", f"data.texture_videos=[{SELF_FRAMES}]",
                                                  "trainer.seed=1", "data.seed=1", steps=4 * STEPS, eval_every=100),
        # issue 29 (session 14): the default model (ego-long) adapted by the fixed recipe on the target log, its
        # synthetic stream its own pretraining domain (real textures, the robust model's nuisances): does the
        # refined teacher make the users' default better? 250 steps
        "adapt_default": _adapt("ego_all.mcap", "data.synthetic=realtex", f"data.texture_videos={tex}",
                                *_robust_overrides(), *REFINE, "pseudo_label.verifier=bundled",
                                checkpoint="bundled:ego-long"),
        # today's recipe (no refinement) as long, so the refined recipe's 1000 steps compare at equal steps
        "adapt_long": _adapt("ego_all.mcap", steps=4 * STEPS, eval_every=100),
        # a real ceiling: the oracle's exact labels for 4x the steps (eval every 100 to see where it stops rising)
        "oracle_long": _oracle(tex, 4 * STEPS, eval_every=100),
        "oracle_long_s1": _oracle(tex, 4 * STEPS, "trainer.seed=1", "data.seed=1", eval_every=100),
        # labels in the target domain: the training side's real textures under the target conditions
        "oracle": _oracle(tex, STEPS),
    }
