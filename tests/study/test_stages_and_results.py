"""Stage bookkeeping (skip / refuse / redo) and the Table-4 aggregation, on real objects."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from kisa_lerobot.lerobot_compat import TRACKING_OFF
from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv
from kisa_lerobot.study.stages import Stage, StageConfigMismatchError, run_stage


def test_stage_runs_once_refuses_other_config_and_redoes_interrupted(tmp_path):
    calls = []

    def work():
        calls.append(1)
        (tmp_path / "s" / "out.txt").write_text("x")
        return {"n": len(calls), "path": tmp_path / "s" / "out.txt"}

    cfg = {"episodes": 3, "names": ("a", "b")}
    assert run_stage(Stage("s", tmp_path / "s", cfg), work, log=lambda _: None)["n"] == 1
    again = run_stage(Stage("s", tmp_path / "s", dict(cfg)), work, log=lambda _: None)
    assert again == {"n": 1, "path": str(tmp_path / "s" / "out.txt")} and len(calls) == 1
    doc = json.loads((tmp_path / "s" / "stage_config.json").read_text())
    assert doc["config"] == {"episodes": 3, "names": ["a", "b"]} and doc["wall_s"] >= 0

    with pytest.raises(StageConfigMismatchError, match=r"episodes"):
        run_stage(Stage("s", tmp_path / "s", {**cfg, "episodes": 4}), work, log=lambda _: None)

    (tmp_path / "s" / ".done").unlink()  # interrupted after it started: redone
    assert run_stage(Stage("s", tmp_path / "s", {**cfg, "episodes": 4}), work, log=lambda _: None)["n"] == 2


def _eval_json(path, done: list[int]):
    from kisa_lerobot.sim.playtable.evaluation import ChainRecord, summarise

    records = [ChainRecord({}, ["open_drawer"] * 5, i, d, 10) for i, d in enumerate(done)]
    summarise(records, 5, "chain", 180).to_json(path)
    return path


def test_table_mean_std_over_seeds_csv_and_plot(tmp_path):
    outcomes = {
        "lcbc": {0: [0, 1, 0, 0], 1: [1, 1, 0, 0], 2: [0, 0, 0, 0]},
        "lisa_kisa": {0: [5, 3, 2, 1], 1: [4, 4, 1, 0], 2: [5, 2, 2, 2]},
    }
    files = {
        m: {s: _eval_json(tmp_path / f"{m}_{s}.json", d) for s, d in per.items()}
        for m, per in outcomes.items()
    }
    summaries = summarise_methods(files, {"lcbc": "LCBC", "lisa_kisa": "LISA+KISA"})
    for s in summaries:
        lens = [np.mean(d) for d in outcomes[s.method].values()]
        sr2 = [100 * np.mean(np.array(d) >= 2) for d in outcomes[s.method].values()]
        assert s.mean("avg_len") == pytest.approx(np.mean(lens))
        assert s.std("avg_len") == pytest.approx(np.std(lens, ddof=1))
        assert s.mean("sr2") == pytest.approx(np.mean(sr2))
    md = markdown_table(summaries, "t", ["note"])
    kisa = summaries[1]
    assert f"| LISA+KISA | 3 | {kisa.mean('sr1'):.1f} ± {kisa.std('sr1'):.1f}%" in md and "- note" in md
    rows = list(
        csv.DictReader(write_csv({"subtask": summaries, "chain": summaries[:1]}, tmp_path / "t.csv").open())
    )
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [
        ("subtask", "lcbc"),
        ("subtask", "lisa_kisa"),
        ("chain", "lcbc"),
    ]
    assert float(rows[1]["avg_len_mean"]) == pytest.approx(kisa.mean("avg_len"), abs=1e-4)
    png = bar_plot({"subtask": summaries, "chain": summaries}, tmp_path / "t.png").read_bytes()
    assert png[:4] == b"\x89PNG"


def test_lerobot_train_command_has_the_required_flags(tmp_path):
    from kisa_lerobot.study.policy_training import PolicyRun

    cmd = PolicyRun("lisa_kisa", 2, tmp_path / "d", "local/x", tmp_path / "o", 10, 4).command()
    for flag in (
        "--policy.type=lisa",
        "--policy.skill_source=annotations",
        "--seed=2",
        "--num_workers=0",
        *TRACKING_OFF,
        "--policy.push_to_hub=false",
        "--policy.device=cpu",
    ):
        assert flag in cmd
    with pytest.raises(ValueError, match="Unknown method"):
        PolicyRun("bc", 0, tmp_path, "x", tmp_path, 1, 1).command()
    assert not any(a.startswith("--ema") for a in cmd)
    plain = PolicyRun("lcbc", 0, tmp_path / "d", "local/x", tmp_path / "o", 10, 4)
    assert plain.pretrained_dir == tmp_path / "o" / "checkpoints" / "last" / "pretrained_model"
    weighted = {
        m: PolicyRun(m, 0, tmp_path / "d", "local/x", tmp_path / "o", 10, 4, completion_weight=3.0).command()
        for m in ("lisa_gt", "lcbc", "lisa")
    }
    assert "--policy.completion_weight=3.0" in weighted["lisa_gt"]  # annotated LISA only: it reads keyframes
    assert not any("completion" in a for m in ("lcbc", "lisa") for a in weighted[m])
    ema = PolicyRun("lcbc", 0, tmp_path / "d", "local/x", tmp_path / "o", 10, 4, ema="warmup")
    assert "--ema.type=warmup" in ema.command() and ema.pretrained_dir.name == "pretrained_model_ema"
    arm = PolicyRun(
        "lcbc", 0, tmp_path / "d", "local/x", tmp_path / "o", 10, 4, extra_args=["--ema.type=power"]
    )
    assert (
        arm.pretrained_dir.name == "pretrained_model_ema"
    )  # an A/B arm's EMA flag is evaluated the same way


def test_window_loading_and_learning_rate_flags(tmp_path):
    from kisa_lerobot.study.policy_training import PolicyRun

    def cmd(method, **kw):
        return PolicyRun(method, 0, tmp_path / "d", "local/x", tmp_path / "o", 10, 4, **kw).command()

    lisa = cmd(
        "lisa_gt",
        num_workers=1,
        lr=1e-3,
        skill_predictor_lr=2e-4,
        window_loading="memory",
        action_history=False,
        instruction_view="clauses",
        d_model=64,
        subtask_instruction_prob=0.0,
        skill_memory=True,
    )
    for flag in (
        "--policy.action_history=false",
        "--policy.d_model=64",
        "--policy.subtask_instruction_prob=0.0",
        "--policy.skill_memory=true",
        "--policy.instruction_view=clauses",
        "--policy.optimizer_lr=0.001",
        "--policy.skill_predictor_lr=0.0002",
        "--policy.window_loading=memory",
        "--dataloader_multiprocessing_context=fork",
    ):
        assert flag in lisa
    lcbc = cmd(  # no skill predictor
        "lcbc", lr=1e-3, skill_predictor_lr=2e-4, instruction_view="clauses", subtask_instruction_prob=0.3
    )
    assert "--policy.optimizer_lr=0.001" in lcbc
    assert not any(
        f.startswith(
            (
                "--policy.skill_predictor_lr",
                "--policy.instruction_view",
                "--policy.window_loading",
                "--policy.subtask_instruction_prob",
            )
        )
        for f in lcbc
    )
    assert not any("multiprocessing_context" in f for f in cmd("lcbc", num_workers=1, device="cuda"))
    # skill discovery and LCBC have no annotated skills to remember
    for method in ("lcbc", "lisa"):
        assert not any(f.startswith("--policy.skill_memory") for f in cmd(method, skill_memory=True))


def test_presets_override_one_base_and_flags_override_presets():
    from kisa_lerobot.study.config import BASE, PRESETS, StudyConfig, resolve

    assert PRESETS["quick"] == {} and all(set(p) <= set(BASE) for p in PRESETS.values())
    ci = resolve(StudyConfig(preset="ci", output_dir="x"))
    assert (
        ci.policy_steps == PRESETS["ci"]["policy_steps"]
        and ci.policy_lr_schedule == BASE["policy_lr_schedule"]
    )
    # a flag wins even when it repeats the base's value
    assert (
        resolve(StudyConfig(preset="ci", policy_steps=BASE["policy_steps"])).policy_steps
        == BASE["policy_steps"]
    )
    full = resolve(StudyConfig(preset="full"))
    assert full.policy_dropout == 0.1 and full.lisa_subtask_instruction_prob == 0.0  # the paper's
    assert ci.lisa_skill_memory and not full.lisa_skill_memory
    with pytest.raises(ValueError, match="--preset must be one of"):
        resolve(StudyConfig(preset="huge"))
    # list fields: empty = the preset's; the standard preset tables the paper's library-wide annotators
    standard = resolve(StudyConfig(preset="standard"))
    assert standard.methods[-2:] == ["lisa_weak_lib", "lisa_kisa_lib"] and "lisa_kisa" not in standard.methods
    assert standard.instruction_modes == ["subtask", "chain"] and standard.policy_seeds == 3
    assert resolve(StudyConfig(preset="standard", methods=["lcbc"])).methods == ["lcbc"]
    assert "lisa_kisa_lib" not in ci.methods and ci.instruction_modes == ["subtask", "chain"]
    with pytest.raises(ValueError, match="drop one of each pair"):  # both would label from the library
        resolve(StudyConfig(preset="standard", methods=["lisa_kisa", "lisa_kisa_lib"], align_to_task=False))
    with pytest.raises(ValueError, match="--methods must be distinct values"):
        resolve(StudyConfig(preset="quick", methods=["lcbc", "lcbc"]))
    assert resolve(StudyConfig(preset="ci", kisa_boundary_offset="-2")).kisa_boundary_offset == "-2"
    assert resolve(StudyConfig(preset="ci", policy_ema="warmup")).policy_ema == "warmup"
    with pytest.raises(ValueError, match="--policy_ema must be 'none' or one of"):
        resolve(StudyConfig(preset="ci", policy_ema="polyak"))
    with pytest.raises(ValueError, match="a whole number of frames or 'calibrated'"):
        resolve(StudyConfig(preset="ci", kisa_boundary_offset="late"))
    with pytest.raises(ValueError, match="--labelled_val_episodes to at least 1"):
        resolve(StudyConfig(preset="ci", kisa_boundary_offset="calibrated", labelled_val_episodes=0))


def test_kisa_camera_key_and_motion_reach_the_demos_and_kisa(tmp_path):
    from kisa_lerobot.study.config import StudyConfig, resolve
    from kisa_lerobot.study.pipeline import demo_config, kisa_train_config

    both = "observation.images.static+observation.images.gripper"
    demos = {"labelled_train": tmp_path / "t", "labelled_test": tmp_path / "v"}
    for camera_key, gripper, motion in ((None, False, None), (both, True, False)):
        r = resolve(StudyConfig(preset="ci", kisa_camera_key=camera_key, kisa_motion=motion))
        assert demo_config(r, "labelled", tmp_path, 0, 1, 1).gripper_camera is gripper
        train = kisa_train_config(r, demos, tmp_path / "kisa", tmp_path / "cache")
        assert train.camera_key == (camera_key or "observation.images.static")
        assert train.motion is (motion is None)  # on in the preset (kisa-train's default), off when asked
    # the small presets train kisa-train's library-wide annotator; the full one the paper's
    from kisa_lerobot.model.losses import LossConfig, library_wide_loss

    quick = kisa_train_config(resolve(StudyConfig()), demos, tmp_path / "kisa", tmp_path / "cache")
    assert quick.camera_key == both and quick.state_keys == "observation.state" and quick.motion
    assert quick.loss == library_wide_loss() and quick.loop.patience == 3 and quick.loop.val_every == 40
    full = kisa_train_config(resolve(StudyConfig(preset="full")), demos, tmp_path / "k", tmp_path / "c")
    assert full.camera_key == "observation.images.static" and full.state_keys is None and not full.motion
    assert full.loss == LossConfig() and full.loop.patience == 0
    with pytest.raises(ValueError, match="--kisa_loss must be one of"):
        resolve(StudyConfig(kisa_loss="best"))
