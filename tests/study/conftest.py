"""One real end-to-end run of ``recipes/train_lisa_kisa.py --preset ci`` (a subprocess, as users
run it) shared by the study tests: real Playtable demos, KISA training, annotation, five
``lerobot-train`` runs and the CALVIN-protocol evaluation, at tiny counts (~2 minutes on 2 cores).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from study_helpers import run_recipe


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The project's tests share 2 cores; one intra-op thread avoids oversubscription."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def study_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("study") / "ci"
    return out, run_recipe(out)
