"""benchmarks/learning_curve.py on tiny counts: every method trains with early stopping, the CSV and
the PNG are written, a rerun resumes instead of retraining."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from dataclasses import replace
from pathlib import Path

import matplotlib.image as mpimg
from pipeline_helpers import small_train_config

from kisa_lerobot.baselines.ft import FTConfig
from kisa_lerobot.baselines.probe import ProbeConfig
from kisa_lerobot.model.refiner import RefinerConfig

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "learning_curve.py"


def _script():
    spec = importlib.util.spec_from_file_location("learning_curve", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve their module by name
    spec.loader.exec_module(module)
    return module


def test_learning_curve_on_tiny_counts(labelled, vision, text, tmp_path):
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset

    lc = _script()
    src, truth, lib = make_synthetic_dataset(
        tmp_path / "src", num_episodes=2, segment_lengths=None, use_videos=False, seed=11, image_size=(48, 48)
    )
    held_out = write_annotated_dataset(src, truth, lib, tmp_path / "held_out")
    tcfg = small_train_config(labelled[3], tmp_path / "unused", tmp_path / "cache", steps=6)
    tcfg = replace(tcfg, loop=replace(tcfg.loop, val_every=3, patience=1))
    cfg = lc.CurveConfig(
        train_roots=[str(labelled[3])],
        val_root=str(held_out),
        test_root=str(held_out),
        sizes=[3, 50],
        output_dir=str(tmp_path / "curve"),
        train=tcfg,
        ft=FTConfig(width=32, steps=6, lr=3e-3, batch_frames=64),
        ft_every=3,
        ft_patience=1,
        probe=ProbeConfig(
            width=32, num_layers=1, num_heads=2, steps=6, val_every=3, patience=1, batch_size=4
        ),
        refiner=RefinerConfig(
            width=32, num_layers=1, num_heads=2, steps=6, val_every=3, patience=1, batch_size=4
        ),
    )
    out = lc.run_curve(cfg, vision, text)
    with open(out / "learning_curve.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["method"], r["size"]) for r in rows) == [
        ("ft", "3"),
        ("kisa", "3"),
        ("kts", "3"),
        ("probe", "3"),
        ("refiner", "3"),
        ("uvd", "3"),
    ]  # 50 demos are not there: skipped, not faked
    for r in rows:
        assert 0.0 <= float(r["strict_f1_100"]) <= float(r["f1_100"]) <= 1.0
        if r["method"] in ("uvd", "kts"):  # unsupervised: nothing trained, no skills named
            assert r["top1"] == "" and r["best_step"] == "0"
        else:
            assert 0.0 <= float(r["top1"]) <= 1.0 and 1 <= int(r["best_step"]) <= 6
    img = mpimg.imread(out / "learning_curve.png")
    assert img.shape[0] > 300 and img.shape[1] > 800
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")}
    assert len(stamps) == 6
    lc.run_curve(cfg, vision, text)  # resumes: every run is already there
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*.json")} == stamps
    # with the robot state, beside the vision-only runs in the same folder
    lc.run_curve(
        replace(cfg, methods=["probe"], sizes=[3], train=replace(tcfg, state_keys="observation.state")),
        vision,
        text,
    )
    with open(out / "learning_curve.csv") as fh:
        methods = [r["method"] for r in csv.DictReader(fh)]
    assert methods.count("probe+state") == 1 and methods.count("probe") == 1
    # the refiner self-trained on unlabelled demos (the plain source: no label columns at all)
    lc.run_curve(
        replace(
            cfg,
            methods=["refiner", "kisa"],
            sizes=[3],
            unlabeled_roots=[str(src.root)],
            unlabeled_sizes=[0, 2, 5],
        ),
        vision,
        text,
    )
    with open(out / "learning_curve.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if r["method"].startswith("refiner")]
    assert [(r["method"], r["unlabelled"]) for r in rows] == [("refiner", "0"), ("refiner+u2", "2")]  # no u5
    run = json.loads((out / "runs" / "refiner+u2_n3_s0.json").read_text())
    assert (
        run["self_training"]["unlabelled_episodes"] == 2 and run["self_training"]["rounds"][0]["round"] == 0
    )
    from kisa_lerobot.pipeline.self_training import SelfTrainingConfig

    lc.run_curve(  # task-listing episodes labelled by KISA aligned to their task
        replace(
            cfg,
            methods=["refiner"],
            sizes=[3],
            unlabeled_roots=[str(src.root)],
            unlabeled_sizes=[2],
            self_training=SelfTrainingConfig(source="task"),
        ),
        vision,
        text,
    )
    run = json.loads((out / "runs" / "refiner+t2_n3_s0.json").read_text())
    assert (
        run["self_training"]["source"] == "task" and run["self_training"]["rounds"][1]["task_labelled"] == 2
    )
    # one augmented view of every labelled demo: the refiner's run only, named and recorded
    from kisa_lerobot.encoders.augment import AugmentConfig

    lc.run_curve(
        replace(
            cfg, methods=["refiner", "probe"], sizes=[3], train=replace(tcfg, augment=AugmentConfig(views=1))
        ),
        vision,
        text,
    )
    run = json.loads((out / "runs" / "refiner+aug1_n3_s0.json").read_text())
    assert run["augmented_views"] == 1
    assert not (out / "runs" / "probe+aug1_n3_s0.json").exists()
    assert lc.split_name("refiner+state+u500") == ("refiner", True, 500, "refiner")
    assert lc.split_name("refiner+t40") == ("refiner", False, 40, "task")
    assert lc.split_name("refiner+state+aug2+t500") == ("refiner", True, 500, "task")
    assert (lc.augmented_views("refiner+state+aug2+t500"), lc.augmented_views("refiner+state")) == (2, 0)


def test_a_nested_flag_keeps_the_curve_defaults():
    """``--train.loop.steps`` must not rebuild ``train`` from TrainConfig's class defaults."""
    lc = _script()
    cfg = lc.parse_config(["--train.loop.steps=7", "--train.state_keys=observation.state", "--sizes=[5]"])
    default = lc.CurveConfig()
    assert cfg.train.loop.steps == 7 and cfg.train.state_keys == "observation.state" and cfg.sizes == [5]
    assert replace(cfg.train, loop=default.train.loop, state_keys=None) == default.train
    assert cfg.train.loop.patience == default.train.loop.patience > 0
