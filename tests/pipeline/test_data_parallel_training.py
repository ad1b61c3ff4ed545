"""``accelerate launch kisa-train`` with 2 processes on the CPU (gloo): data-parallel, resumable, the
single-process checkpoint format, the loss falling as in one process."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import draccus
from pipeline_helpers import small_train_config

from kisa_lerobot.pipeline.annotator import KisaAnnotator
from kisa_lerobot.pipeline.checkpoint import load_checkpoint
from kisa_lerobot.pipeline.training import run_training

BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _history(ckpt_dir: Path) -> dict[int, dict]:
    return {h["step"]: h for h in json.loads((ckpt_dir / "history.json").read_text())}


def test_accelerate_launch_trains_data_parallel_and_resumes_a_checkpoint(
    labelled, trained, vision, text, tmp_path
):
    cfg = small_train_config(labelled[3], tmp_path / "dp", trained[2].cache_dir, steps=10)
    cfg = replace(cfg, loop=replace(cfg.loop, val_every=5), torch_threads=1)
    run_training(cfg, vision, text)  # one process, steps 1-10; the checkpoint both runs resume
    shutil.copytree(tmp_path / "dp", tmp_path / "single")
    # patience on (never reached): the main process broadcasts its early-stopping decision each step
    more = replace(cfg, resume=True, loop=replace(cfg.loop, steps=20, patience=100))
    run_training(replace(more, output_dir=str(tmp_path / "single")), vision, text)  # steps 11-20, one process

    config = tmp_path / "train.yaml"
    with open(config, "w") as f:
        draccus.dump(more, f)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"}
    cmd = [
        BIN / "accelerate",
        "launch",
        "--multi_gpu",  # torchrun's two processes; with no GPU they talk over gloo
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        f"--main_process_port={_free_port()}",
        BIN / "kisa-train",
        f"--config_path={config}",
    ]
    done = subprocess.run([str(c) for c in cmd], env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("checkpoint: ") == 1  # the main process reports, once

    dp, single = load_checkpoint(tmp_path / "dp"), load_checkpoint(tmp_path / "single")
    assert dp.step == single.step == 20 and dp.train["num_processes"] == 2
    assert sorted(p.name for p in (tmp_path / "dp").iterdir()) == sorted(
        p.name for p in (tmp_path / "single").iterdir()
    )
    h_dp, h_one = _history(tmp_path / "dp"), _history(tmp_path / "single")
    assert sorted(h_dp) == sorted(h_one) == [5, 10, 15, 20]
    assert h_dp[10] == h_one[10]  # the shared first half
    start = h_one[10]["val_loss"]
    assert h_dp[20]["val_loss"] < start and h_one[20]["val_loss"] < start  # falling in both
    # two processes x batch 4 (of the 6 training episodes, 3 each) average their gradients: the same
    # descent as one process's batch of 4, closely
    assert abs(h_dp[20]["val_loss"] - h_one[20]["val_loss"]) < 0.5 * (start - h_one[20]["val_loss"])
    KisaAnnotator.from_pretrained(tmp_path / "dp", device="cpu")  # the checkpoint loads for annotation
    # and it resumes like any other: one process continues the data-parallel run to step 25
    run_training(
        replace(more, output_dir=str(tmp_path / "dp"), loop=replace(more.loop, steps=25)), vision, text
    )
    assert load_checkpoint(tmp_path / "dp").step == 25 and sorted(_history(tmp_path / "dp")) == [
        5,
        10,
        15,
        20,
        25,
    ]
