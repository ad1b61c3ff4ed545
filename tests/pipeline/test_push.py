"""``kisa-annotate --push_to_hub``: the annotated dataset arrives on a real HTTP hub on 127.0.0.1
(the loopback hub of the data-layer tests) and reopens with the same annotations."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1] / "data"))
from data_loopback_hub import LoopbackHub  # noqa: E402

from kisa_lerobot.data import open_dataset, read_annotations, read_skills_metadata  # noqa: E402

CHILD = Path(__file__).with_name("_annotate_push_child.py")


def test_annotate_and_push_to_hub(trained, labelled, tmp_path):
    ckpt_dir, result, _ = trained
    repo_id = "kisa-test/annotated-by-kisa"
    with LoopbackHub() as hub:
        env = {
            **os.environ,
            "HF_ENDPOINT": hub.url,
            "HF_TOKEN": "hf_loopback_dummy_token",
            "HF_HOME": str(tmp_path / "hf_home"),
            "HF_HUB_DISABLE_TELEMETRY": "1",
            "OMP_NUM_THREADS": "1",
        }
        env.pop("HF_HUB_OFFLINE", None)
        args = [
            f"--checkpoint={ckpt_dir}",
            f"--root={labelled[0].root}",
            f"--new_root={tmp_path / 'out'}",
            f"--new_repo_id={repo_id}",
            "--push_to_hub=true",
            "--device=cpu",
        ]
        proc = subprocess.run(
            [sys.executable, str(CHILD), *args], env=env, capture_output=True, text=True, timeout=240
        )
        assert proc.returncode == 0, proc.stderr[-4000:]
        assert f"pushed as {repo_id}" in proc.stdout
        state = hub.state
    assert state.unhandled == []
    pulled = state.materialize(repo_id, tmp_path / "pulled")
    assert read_skills_metadata(pulled)["provenance"]["checkpoint_sha256"] == result.checkpoint.sha256
    local = read_annotations(open_dataset(root=tmp_path / "out"))
    assert read_annotations(open_dataset(repo_id, root=pulled)) == local
