"""recipes/ab_lisa_vq.py beside a finished study: it reuses the study's stages, trains each VQ-LISA arm
with its flags through lerobot-train, and tables the arms against the study's LCBC."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

from study_helpers import REPO


def test_ab_reuses_the_study_and_tables_each_arm(study_run):
    root, _ = study_run
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "recipes" / "ab_lisa_vq.py"),
            "--preset=ci",
            f"--output_dir={root}",
            "--progress=false",
            "--arms=[before_fix]",  # one arm: the arm machinery, not the lever, is tested
        ],
        cwd=REPO,
        env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"},
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-4000:]
    for stage in (
        "demos/labelled",
        "demos/policy",
        "eval_chains",
        "policy_data/ground_truth",
        "policies/lcbc",
    ):
        assert f"[skip] {stage}" in proc.stdout, stage  # the study's work, reused
    assert "[run ] ab_lisa_vq/before_fix/eval/subtask/lisa/seed0" in proc.stdout
    out = root / "ab_lisa_vq"
    for arm, (context, estimator, positions) in {"before_fix": ("window", "rotation", "governed")}.items():
        run = (
            out / arm / "policies" / "lisa" / "seed0" / "train" / "checkpoints" / "last" / "pretrained_model"
        )
        policy = json.loads((run / "train_config.json").read_text())["policy"]
        assert policy["skill_source"] == "vq"
        assert (policy["skill_context"], policy["vq_estimator"], policy["vq_bc_positions"]) == (
            context,
            estimator,
            positions,
        )
    from lerobot_policy_lisa import LISAConfig

    default = LISAConfig()  # the default arm passes no flags: it trains with these
    assert (default.skill_source, default.skill_context, default.vq_estimator, default.vq_bc_positions) == (
        "vq",
        "rollout",
        "straight_through",
        "all",
    )
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [
        (mode, m) for mode in ("subtask", "chain") for m in ("lcbc", "before_fix")
    ]
    md = (out / "results.md").read_text()
    assert "| LISA:before_fix" in md and "| LCBC" in md
    perplexity = json.loads((out / "perplexity.json").read_text())
    assert set(perplexity) == {"before_fix"}
    assert all(1.0 <= p <= 20.0 for ps in perplexity.values() for p in ps)  # logged by lerobot-train
    assert (out / "results.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
