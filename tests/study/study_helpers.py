"""Helpers shared by the study tests (a uniquely named module, see tests/pipeline/pipeline_helpers.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RECIPE = REPO / "recipes" / "train_lisa_kisa.py"


def run_recipe(
    output_dir: Path, *extra: str, timeout: int = 1800, preset: str = "ci"
) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MUJOCO_GL": "egl"}
    proc = subprocess.run(
        [
            sys.executable,
            str(RECIPE),
            "--preset",
            preset,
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
