"""recipes/probe_label_shift.py: KISA's boundaries moved later, and LISA+KISA trained on them."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from study_helpers import REPO
from test_ab_policy_levers import _run

from kisa_lerobot.data.annotation import EpisodeAnnotation


@pytest.fixture(scope="module")
def probe():
    spec = importlib.util.spec_from_file_location(
        "probe_label_shift", REPO / "recipes" / "probe_label_shift.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_boundaries_move_later_and_never_collide_or_pass_the_last_frame(probe):
    ann = EpisodeAnnotation.from_keyframes(0, 20, [4, 9, 10, 19], [3, 1, 2, 5])
    moved = probe.shift_boundaries(ann, 2)
    assert [(s.start, s.end, s.skill) for s in moved.segments] == [
        (0, 6, 3),
        (7, 11, 1),
        (12, 12, 2),
        (13, 19, 5),
    ]
    assert moved.keyframes.tolist() == [6, 11, 12, 19]
    assert np.array_equal(moved.skill_index[5:8], [3, 3, 1])  # the frames the shift hands back to skill 3
    crowded = probe.shift_boundaries(EpisodeAnnotation.from_keyframes(0, 6, [2, 3, 4, 5], [0, 1, 2, 3]), 3)
    assert [s.end for s in crowded.segments] == [2, 3, 4, 5]  # no room: each keeps one frame
    assert probe.shift_boundaries(ann, 0) == ann


def test_probe_trains_lisa_kisa_on_the_shifted_labels_beside_the_studys_own(tmp_path):
    root = tmp_path / "study"
    _run(
        "probe_label_shift.py",
        "--preset=ci",
        f"--output_dir={root}",
        "--progress=false",
        "--methods=[lisa_kisa_lib]",
        "--shifts=[0,2]",
    )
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
