"""An outside checker, lerobot-doctor (a dev dependency), on what we write: Playtable demos (the
oracle's labels) and a KISA-annotated copy of the policy demos, both with video and subtask rows.
What its one complaint means is docs/outside_checkers.md."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from kisa_lerobot.commands.annotate import main as kisa_annotate
from kisa_lerobot.data import open_dataset, read_annotations

MUST_PASS = (
    "Metadata & Format Compliance",
    "Temporal Consistency",
    "Video Integrity",
    "Episode Health",
    "Portability",
)


def _doctor(root: Path) -> dict[str, dict]:
    exe = Path(sys.executable).parent / "lerobot-doctor"
    proc = subprocess.run(
        [str(exe), "check", str(root), "--json"], capture_output=True, text=True, timeout=600
    )
    assert proc.stdout.strip(), proc.stderr[-3000:]
    return {c["name"]: c for c in json.loads(proc.stdout)["checks"]}


@pytest.fixture(scope="module")
def checked(study_run, tmp_path_factory) -> dict[str, Path]:
    root, _ = study_run
    annotated = tmp_path_factory.mktemp("doctor") / "kisa_annotated"
    kisa_annotate(
        [
            f"--checkpoint={root / 'kisa' / 'checkpoint'}",
            f"--root={root / 'demos' / 'policy' / 'data' / 'train'}",
            f"--new_root={annotated}",
            "--device=cpu",
        ]
    )
    source = json.loads((root / "demos" / "policy" / "data" / "train" / "meta" / "info.json").read_text())
    copy = json.loads((annotated / "meta" / "info.json").read_text())
    for key in ("observation.state", "observation.environment_state", "action"):  # kisa-annotate keeps names
        assert copy["features"][key]["names"] == source["features"][key]["names"], key
        assert source["features"][key]["names"], key
    return {"playtable demos": root / "demos" / "labelled" / "data" / "train", "kisa-annotated": annotated}


@pytest.mark.parametrize("which", ["playtable demos", "kisa-annotated"])
def test_lerobot_doctor_passes_format_time_video_episodes_and_portability(checked, which):
    checks = _doctor(checked[which])
    for name in MUST_PASS:
        assert checks[name]["severity"] == "PASS", (name, checks[name]["messages"])


@pytest.mark.parametrize("which", ["playtable demos", "kisa-annotated"])
def test_its_feature_consistency_finding_is_language_persistent_read_as_a_shape(checked, which):
    """The checker reads a frame's value of each column as an array and compares its shape between
    episodes. LeRobot's language_persistent holds, at every frame, the whole episode's rows: a list
    as long as the episode's number of segments, so its "shape" is expected to differ between
    episodes. Anything else it finds would be ours to fix."""
    from lerobot.datasets.language import LANGUAGE_PERSISTENT, language_feature_info

    root = checked[which]
    consistency = _doctor(root)["Feature Consistency"]
    failures = [m["message"] for m in consistency["messages"] if m["severity"] != "PASS"]
    for message in failures:
        assert (
            "language_persistent" in message and "observation" not in message and "action" not in message
        ), message
    # our column is LeRobot's: its declared feature, and per episode one row per segment at every frame
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"][LANGUAGE_PERSISTENT] == json.loads(
        json.dumps(language_feature_info()[LANGUAGE_PERSISTENT])
    )
    ds = open_dataset(root=root)
    labels = read_annotations(ds)
    lengths = set()
    for e, ann in labels.items():
        lo, hi = int(ds.meta.episodes[e]["dataset_from_index"]), int(ds.meta.episodes[e]["dataset_to_index"])
        rows = [ds.hf_dataset[i][LANGUAGE_PERSISTENT] for i in (lo, hi - 1)]
        assert rows[0] == rows[1] and len(rows[0]) == len(ann.segments), e
        lengths.add(len(ann.segments))
    assert (len(lengths) > 1) == bool(failures)  # it complains exactly when segment counts differ
