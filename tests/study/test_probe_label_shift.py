"""recipes/probe_label_shift.py: KISA's boundaries moved later, and LISA+KISA trained on them; the
study's own calibrated boundary offset (--kisa_boundary_offset=calibrated) under it."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pandas as pd
from study_helpers import REPO
from test_ab_policy_levers import _run


def stage_lengths(root):
    from kisa_lerobot.data import open_dataset

    ds = open_dataset(None, root=root / "demos" / "labelled" / "data" / "test")
    return [int(n) for n in ds.meta.episodes["length"]]


def test_probe_trains_lisa_kisa_on_the_shifted_labels_beside_the_studys_own(tmp_path):
    root = tmp_path / "study"
    _run(
        "probe_label_shift.py",
        "--preset=ci",
        f"--output_dir={root}",
        "--progress=false",
        "--methods=[lisa_kisa_lib]",
        "--shifts=[0,2]",
        "--kisa_boundary_offset=calibrated",
    )
    stage = json.loads((root / "policy_data" / "kisa_lib" / "stage_config.json").read_text())
    assert stage["config"]["boundary_offset"] == "calibrated"
    calibration = stage["result"]["boundary_offset"]
    stride = -(-(max(stage_lengths(root)) - 1) // (30 - 1))  # the ci preset's 30 sampled frames
    assert set(calibration["agreement"]) == {str(k) for k in range(-stride, stride + 1)}
    best = max(calibration["agreement"].values())
    assert calibration["agreement"][str(calibration["offset"])] == best
    out = root / "probe_label_shift"
    trained = {
        "shift0": root / "policies",  # the study's own run
        "shift2": out / "shift2" / "policies",
    }
    roots = {}
    for arm, policies in trained.items():
        last = policies / "lisa_kisa_lib" / "seed0" / "train" / "checkpoints" / "last" / "pretrained_model"
        roots[arm] = json.loads((last / "train_config.json").read_text())["dataset"]["root"]
    assert roots == {
        "shift0": str(root / "policy_data" / "kisa_lib" / "data"),
        "shift2": str(out / "shift2" / "data"),
    }
    shifted = pd.read_parquet(out / "shift2" / "data" / "data")
    study = pd.read_parquet(root / "policy_data" / "kisa_lib" / "data" / "data")
    assert len(shifted) == len(study) and (shifted["skill_index"] != study["skill_index"]).any()
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [
        (mode, arm) for mode in ("subtask", "chain") for arm in ("shift0", "shift2")
    ]
    assert "`shift2` labels against the oracle's" in (out / "results.md").read_text()


def test_probe_refuses_a_study_without_library_wide_kisa(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "recipes" / "probe_label_shift.py"),
            "--preset=ci",
            f"--output_dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1 and "has no lisa_kisa_lib" in proc.stderr, proc.stderr[-2000:]
    assert not any(tmp_path.iterdir())  # refused before any work
