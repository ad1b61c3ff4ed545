"""One real end-to-end run of ``recipes/train_lisa_kisa.py --preset ci`` (a subprocess, as users
run it) shared by the study tests: real Playtable demos, KISA training, annotation, five
``lerobot-train`` runs and the CALVIN-protocol evaluation, at tiny counts (~2 minutes on 2 cores).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
RECIPE = REPO / "recipes" / "train_lisa_kisa.py"


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The project's tests share 2 cores; one intra-op thread avoids oversubscription."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def run_recipe(output_dir: Path, *extra: str, timeout: int = 400) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [
            sys.executable,
            str(RECIPE),
            "--preset",
            "ci",
            f"--output_dir={output_dir}",
            "--progress=false",
            *extra,
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, proc.stdout[-4000:] + "\n" + proc.stderr[-6000:]
    return proc


@pytest.fixture(scope="session")
def study_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("study") / "ci"
    return out, run_recipe(out)
