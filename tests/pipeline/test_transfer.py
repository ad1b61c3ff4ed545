"""kisa-eval over several tiny test splits in one run: Table 2, the horizon plot, one training per seed."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import draccus
import matplotlib.image as mpimg
import pytest
from pipeline_helpers import small_train_config

from kisa_lerobot.baselines.ft import FTConfig
from kisa_lerobot.pipeline.evaluation import EvalConfig
from kisa_lerobot.pipeline.transfer import parse_test_roots, run_transfer


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
    """Two labelled splits from other seeds, with chains of 2 / 3 and 4 segments."""
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset

    root = tmp_path_factory.mktemp("transfer_splits")
    out = {}
    for name, seed, lengths in (("A", 21, ((9, 8), (7, 9, 8))), ("B", 22, ((6, 7, 6, 7),))):
        src, truth, lib = make_synthetic_dataset(
            root / f"{name}_src",
            num_episodes=len(lengths),
            segment_lengths=lengths,
            use_videos=False,
            seed=seed,
            image_size=(48, 48),
        )
        out[name] = write_annotated_dataset(src, truth, lib, root / name / "test")
    return out


def test_eval_over_several_splits_writes_table2_and_horizon(labelled, splits, vision, text, tmp_path):
    tcfg = small_train_config(labelled[3], tmp_path / "unused", tmp_path / "cache", steps=6)
    cfg = EvalConfig(
        test_roots=[f"first={splits['A']}", str(splits["B"])],  # the bare path is named by its parent: B
        output_dir=str(tmp_path / "transfer"),
        train=tcfg,
        seeds=[0, 1],
        ft=FTConfig(width=32, steps=6, lr=3e-3, batch_frames=64),
    )
    out = run_transfer(cfg, vision, text)
    folder = tmp_path / "transfer"
    # trained once per seed, not once per split
    assert sorted(p.name for p in (folder / "checkpoints").iterdir()) == ["kisa_seed0", "kisa_seed1"]
    md = (folder / "table2.md").read_text()
    for title in (
        "## Strict F1 @100",
        "## Paper-compatible F1 @100",
        "## Top-1",
        "## Every metric, per split",
    ):
        assert title in md
    assert "| Method | first | B |" in md and "**first** (2 episodes)" in md and "**B** (1 episodes)" in md
    with open(folder / "table2.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["split"], r["method"]) for r in rows] == [
        (s, m) for s in ("first", "B") for m in ("KISA", "FT-", "UVD", "KTS")
    ]
    for r in rows:
        assert r["runs"] == ("2" if r["method"] in ("KISA", "FT-") else "1")
        assert float(r["strict_f1_100_mean"]) <= float(r["f1_100_mean"])
        assert (r["top1_mean"] == "n/a") == (r["method"] in ("UVD", "KTS"))
    # the per-split figures are the mean of that split's own episodes
    res = json.loads((folder / "results.json").read_text())
    kisa_b = res["splits"]["B"]["kisa"]
    assert len(kisa_b["per_episode"]) == 2 and len(kisa_b["per_episode"][0]) == 1
    assert kisa_b["per_seed"][1]["f1_100"] == pytest.approx(kisa_b["per_episode"][1][0]["f1_100"])
    # horizon: one point per chain length present (2, 3 and 4 subtasks), pooled over both splits
    with open(folder / "horizon.csv") as fh:
        hz = list(csv.DictReader(fh))
    assert sorted({int(r["subtasks"]) for r in hz}) == [2, 3, 4]
    assert {r["method"] for r in hz} == {"KISA", "FT-", "UVD", "KTS"}
    kisa4 = next(r for r in hz if r["method"] == "KISA" and r["subtasks"] == "4")
    assert kisa4["episodes"] == "1" and float(kisa4["f1_100_mean"]) == pytest.approx(
        (kisa_b["per_seed"][0]["f1_100"] + kisa_b["per_seed"][1]["f1_100"]) / 2
    )
    assert out["horizon"]["UVD"][4]["top1"] is None
    img = mpimg.imread(folder / "horizon.png")
    assert img.shape[0] > 300 and img.shape[1] > 800


def test_test_roots_from_the_command_line():
    cfg = draccus.parse(EvalConfig, args=["--test_roots=[L1=a/l1/test,b/l2/test]", "--horizon_splits=[l2]"])
    assert parse_test_roots(cfg.test_roots) == [("L1", Path("a/l1/test")), ("l2", Path("b/l2/test"))]
    assert cfg.horizon_splits == ["l2"]
    with pytest.raises(ValueError, match="must differ"):
        parse_test_roots(["x/l1/test", "y/l1/test"])
