"""recipes/ab_policy_levers.py and recipes/diagnose_policies.py beside a finished study."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

from study_helpers import REPO

ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}


def _run(script: str, *args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, str(REPO / "recipes" / script), *args],
        cwd=REPO,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-4000:]
    return proc


def test_an_arms_budget_scales_the_presets_steps():
    from kisa_lerobot.study.ab import Arm

    assert Arm(steps=2.0).steps_for(2000) == 4000 and Arm(steps=0.4).steps_for(2) == 1


def test_levers_reuse_the_study_and_train_each_arm_with_its_flags_and_budget(study_run):
    root, _ = study_run
    proc = _run(
        "ab_policy_levers.py",
        "--preset=ci",
        f"--output_dir={root}",
        "--progress=false",
        "--arms=[default,chunk10_ensemble,ema_warmup]",
        "--ab_methods=[lisa_gt]",
    )
    for stage in ("demos/policy", "eval_chains", "policy_data/ground_truth", "policies/lisa_gt"):
        assert f"[skip] {stage}" in proc.stdout, stage  # the study's work, reused: default is the study
    out = root / "ab_policy_levers"
    chunked = out / "chunk10_ensemble" / "policies" / "lisa_gt" / "seed0" / "train" / "checkpoints" / "last"
    policy = json.loads((chunked / "pretrained_model" / "train_config.json").read_text())["policy"]
    assert (policy["chunk_size"], policy["temporal_ensemble_coeff"]) == (10, 0.01)
    # LeRobot's EMA arm is evaluated with the averaged weights it saves beside the last ones
    ema_last = out / "ema_warmup" / "policies" / "lisa_gt" / "seed0" / "train" / "checkpoints" / "last"
    assert (ema_last / "pretrained_model_ema" / "model.safetensors").is_file()
    ema_eval = json.loads(
        (out / "ema_warmup" / "eval" / "subtask" / "lisa_gt" / "seed0" / "stage_config.json").read_text()
    )
    assert ema_eval["config"]["checkpoint"] == str(ema_last / "pretrained_model_ema")
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [
        (mode, f"lisa_gt:{a}")
        for mode in ("subtask", "chain")
        for a in ("default", "chunk10_ensemble", "ema_warmup")
    ]
    assert "training" in (out / "results.md").read_text()  # each row's wall time is reported
    budget = json.loads((out / "budget.json").read_text())  # what a curve over steps reads
    assert {row: b["steps"] for row, b in budget.items()} == {
        "lisa_gt:default": 2,
        "lisa_gt:chunk10_ensemble": 2,
        "lisa_gt:ema_warmup": 2,
    }
    assert all(len(b["train_s"]) == 1 and b["train_s"][0] > 0 for b in budget.values())


def test_diagnostics_of_a_finished_study(study_run):
    from kisa_lerobot.study.diagnostics import JOINT_TASKS

    root, _ = study_run
    _run(
        "diagnose_policies.py",
        "--preset=ci",
        f"--output_dir={root}",
        "--progress=false",
        "--episodes_per_task=1",
        "--max_demo_episodes=2",
        "--closed_loop_chains=1",
    )
    doc = json.loads((root / "diagnostics" / "diagnostics.json").read_text())
    per_task = doc["oracle_skill"]["lisa_gt"][0]
    assert set(per_task) == set(doc["tasks"]) and all(v["attempts"] == 1 for v in per_task.values())
    accuracy = doc["high_level"]["lisa_gt"][0]
    assert set(accuracy) == {"chain/train", "chain/eval", "subtask/train", "subtask/eval"}
    assert all(0.0 <= a <= 1.0 for a in accuracy.values())
    assert set(doc["chaining"]) == {"subtask", "chain"} and "lcbc" in doc["chaining"]["subtask"]
    assert 0.0 < doc["scene_state_bound"] <= 5.0
    closed = doc["closed_loop"]["lisa_gt"]
    assert set(closed) == {f"{m}/{p}" for m in ("subtask", "chain") for p in ("eval", "train")}
    for (run,) in closed.values():  # one seed, one chain: its attempts are scored
        assert run["attempts"] >= 1 and 0.0 <= run["right_skill_steps"] <= 1.0
        assert run["failed"] <= run["attempts"] and 0.0 <= run["avg_len"] <= 5.0
    (chains,) = doc["oracle_chains"]["lisa_gt"]  # the study's chains, the oracle's skill
    assert 0.0 <= chains["avg_len"] <= 5.0 and chains["task_attempts"]
    assert all(chains["task_successes"][t] <= n for t, n in chains["task_attempts"].items())
    for task, cells in chains["joint_start"].items():  # each joint task's attempts, split by its start
        assert sum(n for _, n in cells.values()) == chains["task_attempts"].get(task, 0)
        gaps = chains["joint_shortfall"][task]  # a failed attempt's joint stayed short of the threshold
        assert {where: len(g) for where, g in gaps.items()} == {
            where: n - k for where, (k, n) in cells.items()
        }
        assert all(0.0 < g <= JOINT_TASKS[task][3] for g in gaps["end"] + gaps["part-way"])
    assert doc["study_subtask"]["lisa_gt"] == [
        json.loads((root / "eval" / "subtask" / "lisa_gt" / "seed0" / "result.json").read_text())["avg_len"]
    ]
    assert "oracle's skill at every decision" in (root / "diagnostics" / "results.md").read_text()
    assert (root / "diagnostics" / "low_level.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_act_peer_trains_lerobots_act_on_one_tasks_segments(study_run, tmp_path):
    import shutil

    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, _ = study_run
    copy = tmp_path / "study"
    shutil.copytree(root, copy)  # the peer's folders stay out of the shared study
    episodes = json.loads(
        (copy / "demos" / "policy" / "data" / "train" / "meta" / "playtable_episodes.json").read_text()
    )
    task = episodes[0]["tasks"][0]
    _run(
        "act_peer.py",
        "--preset=ci",
        f"--output_dir={copy}",
        "--progress=false",
        "--act_steps=2",
        "--episodes_per_task=1",
        f"--act_tasks=[{task}]",
    )
    ds = LeRobotDataset(
        f"local/act_peer_{task}", root=copy / "act_peer" / "data" / task, video_backend="pyav"
    )
    lengths = [
        k + 1 - s
        for e in episodes
        for t, s, k in zip(
            e["tasks"], [0, *[x + 1 for x in e["keyframes"][:-1]]], e["keyframes"], strict=True
        )
        if t == task
    ]
    assert list(np.diff([0, *ds.meta.episodes["dataset_to_index"]])) == lengths  # one episode per segment
    doc = json.loads((copy / "act_peer" / "act_peer.json").read_text())
    assert set(doc["act"]) == {task} and 0.0 <= doc["act"][task] <= 1.0
    config = json.loads(
        (
            copy / "act_peer" / task / "train" / "checkpoints" / "last" / "pretrained_model" / "config.json"
        ).read_text()
    )
    assert (
        config["type"] == "act" and config["chunk_size"] == 20 and config["temporal_ensemble_coeff"] == 0.01
    )
