"""push_to_hub of an annotated dataset against a real HTTP hub on 127.0.0.1.

The push runs in a child process so that HF_ENDPOINT and HF_TOKEN are in its environment before
huggingface_hub is imported (it reads them at import time); the hub runs here, in a thread.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from data_helpers import tree_checksums
from data_loopback_hub import LoopbackHub

from kisa_lerobot.data.dataset_io import open_dataset
from kisa_lerobot.data.ground_truth import read_annotations
from kisa_lerobot.data.hub import push_annotated_dataset

CHILD = Path(__file__).with_name("_push_child.py")


def test_push_round_trip(annotated_root, synthetic, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, truth, library, _ = synthetic
    repo_id = "kisa-test/synthetic-annotated"
    with LoopbackHub() as hub:
        env = {
            **os.environ,
            "HF_ENDPOINT": hub.url,
            "HF_TOKEN": "hf_loopback_dummy_token",
            "HF_HOME": str(tmp_path / "hf_home"),
            "HF_HUB_DISABLE_TELEMETRY": "1",
        }
        env.pop("HF_HUB_OFFLINE", None)
        proc = subprocess.run(
            [sys.executable, str(CHILD), str(annotated_root), repo_id, "my-tag"],
            env=env,
            capture_output=True,
            text=True,
            timeout=240,
        )
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert f"URL {hub.url}/datasets/{repo_id}" in proc.stdout
        state = hub.state
    assert state.unhandled == []
    assert ("POST", "/api/repos/create") in state.requests
    repo = state.repos[repo_id]
    assert repo.repo_type == "dataset" and repo.private is True
    assert repo.tags == {"v3.0": "main"}

    pulled = state.materialize(repo_id, tmp_path / "pulled")
    uploaded = tree_checksums(pulled)
    local = tree_checksums(annotated_root)
    assert {k: v for k, v in uploaded.items() if k != "README.md"} == local  # every file, byte for byte
    assert "meta/skills.json" in uploaded

    card = (pulled / "README.md").read_text()
    assert "annotated by **kisa-lerobot**" in card
    assert library.sha256() in card and all(name in card for name in library.names)
    assert '"annotator": "ground_truth"' in card and "my-tag" in card and "kisa-lerobot" in card

    ds = LeRobotDataset(repo_id, root=pulled, video_backend="pyav")
    assert read_annotations(ds) == truth
    ref = open_dataset(root=annotated_root)
    for i in (0, len(ds) // 2, len(ds) - 1):
        a, b = ds[i], ref[i]
        assert a.keys() == b.keys()
        for key in a:
            if hasattr(a[key], "numpy"):
                assert (a[key] == b[key]).all(), key
            else:
                assert a[key] == b[key], key
    assert json.loads((pulled / "meta/skills.json").read_text())["library_sha256"] == library.sha256()


def test_push_refuses_unannotated_dataset(synthetic):
    with pytest.raises(FileNotFoundError, match="not written by kisa-lerobot"):
        push_annotated_dataset(synthetic[3], "kisa-test/never-pushed")
