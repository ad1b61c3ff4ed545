"""kisa-eval on a tiny split: Table 1 and Table 3 files with a row per method, per-episode plots."""

from __future__ import annotations

import csv
import json
from dataclasses import replace

import draccus
import matplotlib.image as mpimg
import pytest
from pipeline_helpers import small_train_config

from kisa_lerobot.baselines.ft import FTConfig
from kisa_lerobot.cli import ConfigError, parse_config
from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
from kisa_lerobot.model.losses import LossConfig, library_wide_loss
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, output_paths
from kisa_lerobot.pipeline.evaluation import ABLATIONS, EvalConfig, _ablation_config, run_evaluation
from kisa_lerobot.pipeline.training import LoopConfig, TrainConfig


@pytest.fixture(scope="module")
def test_split(tmp_path_factory):
    """A separate labelled split drawn from another seed (never seen in training or validation)."""
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset

    root = tmp_path_factory.mktemp("test_split")
    src, truth, lib = make_synthetic_dataset(
        root / "src", num_episodes=3, segment_lengths=None, use_videos=False, seed=11, image_size=(48, 48)
    )
    return write_annotated_dataset(src, truth, lib, root / "labelled")


def small_eval_config(labelled, test_split, tmp_path, **kw) -> EvalConfig:
    """kisa-eval with 8 KISA and FT- steps of a tiny model on the 3-episode test split."""
    return EvalConfig(
        test_root=str(test_split),
        output_dir=str(tmp_path / "eval"),
        train=small_train_config(labelled[3], tmp_path / "unused", tmp_path / "cache", steps=8),
        seeds=[0, 1],
        ft=FTConfig(width=32, steps=8, lr=3e-3, batch_frames=64),
        **kw,
    )


def test_eval_writes_table1_table3_and_plots(labelled, test_split, vision, text, tmp_path):
    cfg = small_eval_config(labelled, test_split, tmp_path, ablation_seeds=[1], max_plots=2)
    out = run_evaluation(cfg, vision, text)
    md = (tmp_path / "eval" / "table.md").read_text()
    assert "## Table 1" in md and "## Table 3" in md
    assert "(ablations on seeds [1])" in md and "camera(s) `observation.images.top`" in md
    for row in (
        "| KISA |",
        "| FT- (frame-level fine-tune) |",
        "| UVD |",
        "| KTS |",
        "| Raw efficientnet-lite0 similarity | n/a",
    ):
        assert row in md, row
    for label in ("w/o monotonic alignment", "paper's loss (+ history", "w/o temporal module"):
        assert label in md
    with open(tmp_path / "eval" / "table.csv") as fh:
        rows = {r["method"]: r for r in csv.DictReader(fh)}
    assert len(rows) == 10
    # the synthetic tasks are chains of library skills: KISA aligned to them and the durations alone
    assert "## Given each episode's chain of skills" in md
    aligned, instr = (
        rows["KISA aligned to the task's chain"],
        rows["Instruction order + durations, no vision"],
    )
    assert aligned["group"] == instr["group"] == "aligned"
    assert aligned["runs"] == "2" and instr["runs"] == "1"
    for r in (aligned, instr):  # the task gives the number of segments: no number error
        assert float(r["number_error_mean"]) == 0.0 and 0.0 <= float(r["top1_mean"]) <= 1.0
    kisa = rows["KISA"]
    assert kisa["runs"] == "2" and 0.0 <= float(kisa["f1_100_mean"]) <= 1.0 and float(kisa["top1_std"]) >= 0.0
    assert rows["UVD"]["top1_mean"] == "n/a" and rows["UVD"]["runs"] == "1"
    # strict columns come first; each method ends on the last frame, whose free match only the
    # paper-compatible F1 counts, so strict F1 can never be above it
    header = md.splitlines()[
        md.splitlines().index("## Table 1 — keyframe identification and skill annotation") + 2
    ]
    assert header.index("Strict F1 @100") < header.index("Strict MAE @100") < header.index("| F1 @100")
    for name in ("KISA", "FT- (frame-level fine-tune)", "UVD", "KTS"):
        assert float(rows[name]["strict_f1_100_mean"]) <= float(rows[name]["f1_100_mean"]), name
    ablation_rows = [r for r in rows.values() if r["group"] == "ablation"]
    assert len(ablation_rows) == 3 and all(r["runs"] == "1" for r in ablation_rows)
    # confusion matrices of the skill-naming methods: frames of each true skill by predicted skill
    confusions = sorted(p.name for p in (tmp_path / "eval" / "confusion").iterdir())
    assert "kisa.csv" in confusions and "kisa.png" in confusions and "ft.csv" in confusions
    assert not any(n.startswith(("uvd", "kts")) for n in confusions)
    with open(tmp_path / "eval" / "confusion" / "kisa.csv") as fh:
        table = list(csv.reader(fh))
    skill_frames = sum(int(x) for r in table[1:] for x in r[1:])
    assert table[0][-1] == "unknown" and len(table[0]) == len(table) + 1
    ds = open_dataset(None, root=test_split)
    truth = read_annotations(ds, read_skill_library(ds.root)).values()
    assert skill_frames == 2 * sum(int((t.skill_index >= 0).sum()) for t in truth)  # 2 seeds
    assert 0.0 <= float(kisa["mirror_error_mean"]) <= 1.0 - float(kisa["top1_mean"])
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert results["meta"]["test_episodes"] == 3
    assert all(len(seed_rows) == 3 for seed_rows in results["methods"]["kisa"]["per_episode"])
    assert len(list((tmp_path / "eval" / "checkpoints").iterdir())) == 2 + 3  # full: 2 seeds, ablations: 1
    # 2 episodes x 2 figures, and a confusion matrix of each skill-naming method: KISA, its 3 ablations,
    # FT-, KISA aligned and the instruction-only reference
    assert len(out["plots"]) == 4 + 7
    for p in out["plots"]:
        img = mpimg.imread(p)
        wide = 300 if p.parent.name == "confusion" else 800  # a square matrix of the 3-skill library
        assert img.shape[0] > 200 and img.shape[1] > wide, p
    with pytest.raises(FileExistsError):
        run_evaluation(cfg, vision, text)


def test_eval_resumes_from_its_finished_trainings(labelled, test_split, vision, text, tmp_path):
    """An interrupted kisa-eval continues with --resume: finished KISA trainings are loaded, not
    trained again, an unfinished one is trained again, and the tables come out the same (KISA's
    offline-refiner row included); a finished training with other settings is refused."""

    from kisa_lerobot.model.refiner import RefinerConfig
    from kisa_lerobot.pipeline.checkpoint import CheckpointMismatchError

    cfg = small_eval_config(labelled, test_split, tmp_path, ablations=[], max_plots=0, task_aligned=False)
    tiny = RefinerConfig(width=16, num_heads=2, num_layers=1, steps=6, val_every=3, batch_size=4)
    cfg = replace(cfg, train=replace(cfg.train, refiner=tiny))
    run_evaluation(cfg, vision, text)
    first = json.loads((tmp_path / "eval" / "results.json").read_text())["methods"]
    ckpts = tmp_path / "eval" / "checkpoints"
    stamps = {p.name: (p / "model.safetensors").stat().st_mtime_ns for p in ckpts.iterdir()}
    # interrupted while seed 1 trained: its history.json (written last) is missing, no tables yet
    (ckpts / "kisa_seed1" / "history.json").unlink()
    for name in ("results.json", "table.md", "table.csv"):
        (tmp_path / "eval" / name).unlink()
    with pytest.raises(FileExistsError, match="--resume=true"):
        run_evaluation(cfg, vision, text)
    run_evaluation(replace(cfg, resume=True), vision, text)
    again = json.loads((tmp_path / "eval" / "results.json").read_text())["methods"]
    assert (ckpts / "kisa_seed0" / "model.safetensors").stat().st_mtime_ns == stamps["kisa_seed0"]
    assert (ckpts / "kisa_seed1" / "model.safetensors").stat().st_mtime_ns != stamps["kisa_seed1"]
    assert (ckpts / "kisa_seed1" / "history.json").is_file()
    for method in ("kisa", "kisa_refined", "ft", "uvd", "kts"):
        assert again[method]["per_seed"] == first[method]["per_seed"], method
    assert len(again["kisa_refined"]["per_seed"]) == 2
    assert "| KISA + offline refiner (whole episode) |" in (tmp_path / "eval" / "table.md").read_text()
    unrefined = replace(cfg, resume=True, train=replace(cfg.train, refiner=RefinerConfig(enabled=False)))
    with pytest.raises(CheckpointMismatchError, match="other settings \\(refiner\\)"):
        run_evaluation(unrefined, vision, text)
    other = replace(cfg, resume=True, train=replace(cfg.train, width=16))
    with pytest.raises(CheckpointMismatchError, match="kisa_seed0 holds a KISA training with other settings"):
        run_evaluation(other, vision, text)
    from kisa_lerobot.encoders.augment import AugmentConfig

    viewed = replace(cfg, resume=True, train=replace(cfg.train, augment=AugmentConfig(views=1)))
    with pytest.raises(CheckpointMismatchError, match="other settings \\(.*augment"):
        run_evaluation(viewed, vision, text)


def test_command_configs_parse():
    t = parse_config(TrainConfig, ["--dataset_root=d", "--loop.steps=7", "--loss.use_monotonic=false"], "t")
    assert t.loop.steps == 7 and not t.loss.use_monotonic and t.loop.weight_decay == 2e-5
    # a nested flag keeps the command's own settings of the group's other fields (kisa-train's loss is
    # not LossConfig's class defaults, the paper's)
    assert t.loss == replace(library_wide_loss(), use_monotonic=False) and t.loss.alpha == 1.0
    assert draccus.parse(TrainConfig, args=["--loss.use_monotonic=false"]).loss.alpha == 0.1  # bare draccus
    assert parse_config(TrainConfig, ["--state_keys=null"], "t").state_keys is None  # vision only
    paper = _ablation_config(t, "paper_loss").loss
    assert paper == replace(LossConfig(), use_monotonic=False)
    with pytest.raises(ConfigError, match="--ablations='\\[paper_loss\\]'"):
        _ablation_config(t, "no_history_negatives")
    e = parse_config(EvalConfig, ["--test_root=t", "--train.loop.patience=2", "--seeds=[0,1,2]"], "e")
    assert e.seeds == [0, 1, 2] and e.train.loop == replace(LoopConfig(), patience=2)
    assert e.train.loss == library_wide_loss() and e.ablations == list(ABLATIONS)
    a = draccus.parse(  # lerobot-edit-dataset's names: --repo_id / --root = source, --new_* = the copy
        AnnotateConfig,
        args=["--checkpoint=c", "--root=d", "--new_root=o", "--push_to_hub=true", "--new_repo_id=u/x"],
    )
    assert (
        a.push_to_hub and a.new_repo_id == "u/x" and a.root == "d" and a.new_root == "o" and a.repo_id is None
    )
    a = draccus.parse(AnnotateConfig, args=["--repo_id=u/src", "--episodes=[0,3]", "--keep_subtasks=true"])
    assert a.episodes == [0, 3] and a.keep_subtasks and output_paths(a)[0] == "u/src_annotated"
