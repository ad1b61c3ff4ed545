"""The recipe end to end at tiny counts, its outputs, and that a second run does no work."""

from __future__ import annotations

import csv
import json

from study_helpers import run_recipe

from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
from kisa_lerobot.model.chain_alignment import parse_chain

METHODS = ["lcbc", "lisa", "lisa_weak", "lisa_kisa", "lisa_gt"]
MODES = ["subtask", "chain"]


STUDY_FOLDERS = {"demos", "eval_chains", "kisa", "policy_data", "policies", "eval", "results"}


def _stage_dirs(root):
    """The study's own stages: not those the A/B and diagnostic recipes add beside it (their tests run
    on the same study, in any order)."""
    return sorted(
        p.parent for p in root.rglob("stage_config.json") if p.relative_to(root).parts[0] in STUDY_FOLDERS
    )


def test_recipe_produces_table_plot_and_records_every_stage(study_run):
    root, proc = study_run
    res = root / "results"
    md = (res / "results.md").read_text()
    for label in ("LCBC", "LISA+weak", "LISA+KISA", "LISA+GT"):
        assert f"| {label}" in md
    for title in ("(subtask mode)", "(chain mode)"):  # both instruction modes, side by side
        assert title in md
    rows = list(csv.DictReader((res / "results.csv").open()))
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [(m, x) for m in MODES for x in METHODS]
    for r in rows:
        assert 0.0 <= float(r["avg_len_mean"]) <= 5.0 and int(r["num_seeds"]) == 1
        srs = [float(r[f"sr{k}_mean"]) for k in range(1, 6)]
        assert srs == sorted(srs, reverse=True)  # success at k can only fall with k
    png = (res / "results.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

    stages = {str(d.relative_to(root)) for d in _stage_dirs(root)}
    expected = {"demos/labelled", "demos/policy", "eval_chains", "kisa", "results"}
    expected |= {f"policy_data/{v}" for v in ("ground_truth", "kisa", "weak")}
    expected |= {f"policies/{m}/seed0" for m in METHODS}
    expected |= {f"eval/{mode}/{m}/seed0" for mode in MODES for m in METHODS}
    assert stages == expected
    for d in _stage_dirs(root):
        doc = json.loads((d / "stage_config.json").read_text())
        assert (d / ".done").is_file() and doc["config"] and "finished" in doc, d

    # each LISA variant trained (through lerobot-train) on its own annotated copy
    for m, variant, source in (("lisa_kisa", "kisa", "annotations"), ("lisa", "ground_truth", "vq")):
        train_cfg = json.loads(
            (
                root / "policies" / m / "seed0" / "train/checkpoints/last/pretrained_model/train_config.json"
            ).read_text()
        )
        assert train_cfg["dataset"]["root"] == str(root / "policy_data" / variant / "data")
        assert train_cfg["policy"]["skill_source"] == source
    # the small presets: map-style dataset (uniform sampling), windows gathered in memory; dropout 0
    assert train_cfg["dataset"]["streaming"] is False
    assert train_cfg["policy"]["window_loading"] == "memory"
    assert train_cfg["policy"]["dropout"] == 0.0
    for variant in ("ground_truth", "kisa", "weak"):  # training copies: skill columns, no language rows
        features = json.loads((root / "policy_data" / variant / "data/meta/info.json").read_text())[
            "features"
        ]
        assert "skill_index" in features and "language_persistent" not in features, variant
        # the demos' dimension names survive every copy (annotation, the state-only training copy)
        assert features["observation.state"]["names"][:3] == ["tcp_x", "tcp_y", "tcp_z"], variant
        assert len(features["observation.environment_state"]["names"]) == 24, variant
        assert features["action"]["names"][-1] == "gripper", variant
    skills = json.loads((root / "policy_data/kisa/data/meta/skills.json").read_text())
    assert "kisa" in json.dumps(skills)  # provenance of the KISA-annotated copy
    # the presets align both annotators to each demo's chain instruction: its skills, in its order
    library = read_skill_library(root / "policy_data/ground_truth/data")
    demos = open_dataset(root=root / "demos/policy/data/train")
    for variant in ("kisa", "weak"):
        labels = read_annotations(open_dataset(root=root / "policy_data" / variant / "data"))
        for e, ann in labels.items():
            order = parse_chain(demos.meta.episodes[e]["tasks"][0], library.aliases())
            assert [s.skill for s in ann.segments] == order, (variant, e)
    assert "instruction order + durations only, no vision" in md

    # all evaluations on the same chains and env seeds, in both modes
    evals = [
        json.loads((root / "eval" / mode / m / "seed0" / "result.json").read_text())
        for mode in MODES
        for m in METHODS
    ]
    assert {json.dumps([(c["tasks"], c["seed"]) for c in e["chains"]]) for e in evals}.__len__() == 1
    assert all(e["num_chains"] == 2 and len(e["success_at"]) == 5 for e in evals)
    assert [e["instruction_mode"] for e in evals] == [mode for mode in MODES for _ in METHODS]
    # the demos exclude the study's evaluation chains (their own list: eval_chains, eval_seed)
    demo_cfg = json.loads((root / "demos/policy/stage_config.json").read_text())["config"]
    assert (demo_cfg["eval_num_chains"], demo_cfg["eval_seed"]) == (2, 1000)


def test_the_console_shows_the_jobs_own_output_only(study_run):
    """Every stage of the main job, demos to results: no dependency's traceback (LeRobot's torchcodec
    probe), no fork-with-threads warning (the warm training server), no encoder chatter per video."""
    _, proc = study_run
    console = proc.stdout + proc.stderr
    assert "[run ] results" in console  # the whole job ran
    for noise in ("Traceback", "fork()", "Falling back to 'pyav'", "Svt[", "moov atom"):
        assert noise not in console, (noise, console[-3000:])


def test_second_run_skips_every_stage(study_run):
    root, _ = study_run
    before = {d: (d / ".done").stat().st_mtime_ns for d in _stage_dirs(root)}
    proc = run_recipe(root, timeout=200)
    assert "[run ]" not in proc.stdout, proc.stdout[-3000:]
    assert proc.stdout.count("[skip]") == len(before)
    assert {d: (d / ".done").stat().st_mtime_ns for d in _stage_dirs(root)} == before


def test_changed_config_is_refused(study_run):
    import subprocess
    import sys

    from study_helpers import RECIPE, REPO

    root, _ = study_run
    proc = subprocess.run(
        [sys.executable, str(RECIPE), "--preset", "ci", f"--output_dir={root}", "--labelled_episodes=5"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=200,
    )
    assert proc.returncode != 0 and "was finished with a different config" in proc.stderr
    assert "train_episodes" in proc.stderr  # the differing key is named


def test_standard_preset_on_tiny_counts_tables_the_papers_comparison(tmp_path):
    """The standard preset's own settings (the paper's methods: annotators from the whole library, and
    the oracle; both instruction modes) with the ci preset's counts."""
    from kisa_lerobot.pipeline.checkpoint import REFINER_FILE
    from kisa_lerobot.study.config import PAPER_METHODS, PRESETS

    counts = [f"--{k}={v}" for k, v in PRESETS["ci"].items()]
    root = tmp_path / "standard"
    run_recipe(root, *counts, "--kisa_boundary_offset=calibrated", preset="standard")
    md = (root / "results" / "results.md").read_text()
    assert "`kisa_lib` boundaries moved" in md and "calibrated on the labelled validation demos" in md
    assert "(subtask mode)" in md and "(chain mode)" in md
    for label in (
        "LISA+KISA (library-wide, refined)",
        "LISA+weak (UVD+FT-, library-wide)",
        "LISA+GT (oracle)",
    ):
        assert f"| {label} |" in md
    assert "(aligned)" not in md and "--align_to_task" not in md  # no note on labels nobody trains on
    rows = list(csv.DictReader((root / "results" / "results.csv").open()))
    assert [(r["instruction_mode"], r["method"]) for r in rows] == [
        (mode, m) for mode in ("subtask", "chain") for m in PAPER_METHODS
    ]
    assert (root / "kisa" / "checkpoint" / REFINER_FILE).is_file()  # the library-wide labels are refined
    stages = {str(d.relative_to(root)) for d in _stage_dirs(root)}
    variants = {d.removeprefix("policy_data/") for d in stages if d.startswith("policy_data/")}
    assert variants == {"ground_truth", "kisa_lib", "weak_lib"}  # no aligned labels nobody trains on
    conf = {
        v: json.loads((root / "policy_data" / v / "stage_config.json").read_text())["config"]["align_to_task"]
        for v in ("kisa_lib", "weak_lib")
    }
    assert conf == {"kisa_lib": False, "weak_lib": False}
    library = read_skill_library(root / "policy_data/ground_truth/data")
    demos = open_dataset(root=root / "demos/policy/data/train")
    for variant in ("kisa_lib", "weak_lib"):  # every segment labelled with a skill of the library
        labels = read_annotations(open_dataset(root=root / "policy_data" / variant / "data"))
        assert set(labels) == set(range(demos.meta.total_episodes))
        assert all(0 <= s.skill < len(library) for a in labels.values() for s in a.segments)
