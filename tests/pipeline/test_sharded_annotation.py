"""kisa-annotate on datatrove's local executor: the serial run's bytes, and a killed rank resumed."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kisa_lerobot.data.output_lock import OutputBusyError, exclusive_output
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, run
from kisa_lerobot.pipeline.sharded_annotation import AnnotateShard


def _config(trained, labelled, out: Path, **kw) -> AnnotateConfig:
    # one torch thread in every run: float sums depend on the thread count (see --torch_threads)
    return AnnotateConfig(
        checkpoint=str(trained[0]),
        root=str(labelled[0].root),
        new_root=str(out),
        device="cpu",
        torch_threads=1,
        **kw,
    )


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def serial(trained, labelled, tmp_path_factory) -> Path:
    return run(_config(trained, labelled, tmp_path_factory.mktemp("serial") / "out"))


def test_two_local_workers_write_the_serial_runs_bytes(serial, trained, labelled, tmp_path):
    # "fork" lets the two worker processes reuse this process's imports (datatrove's default,
    # forkserver, imports torch and LeRobot again in each)
    out = run(_config(trained, labelled, tmp_path / "out", executor="local", workers=2, start_method="fork"))
    files = _files(out)
    assert files.keys() == _files(serial).keys() and any(k.startswith("data/") for k in files)
    assert files == _files(serial)  # data files and meta, byte for byte
    assert not (tmp_path / ".out.kisa-work").exists()  # shards and logs go once the output is written


SET_ORDER = (
    "import json; print(json.dumps(list({k for s in [dict.fromkeys(['keyframe', 'skill_index', "
    "'skill_confidence'])] for k in s})))"
)


def _set_order(seed: int | None) -> list[str]:
    """The order a set of the three annotation columns iterates in, in a process with this string
    hash seed (None: the one this process has), built as LeRobot's ``aggregate_stats`` builds its keys."""
    if seed is None:
        return list({k for s in [dict.fromkeys(["keyframe", "skill_index", "skill_confidence"])] for k in s})
    env = {**os.environ, "PYTHONHASHSEED": str(seed)}
    out = subprocess.run(
        [sys.executable, "-c", SET_ORDER], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def test_a_sharded_run_in_a_process_of_another_hash_seed_writes_the_same_stats_bytes(
    serial, trained, labelled, tmp_path
):
    """meta/stats.json used to take its annotation keys in a set's order, which a string hash seed
    (random per process) decides: a run of the CLI next to the serial one reordered them."""
    seed = next(s for s in range(100) if _set_order(s) != _set_order(None))
    cfg = _config(trained, labelled, tmp_path / "out", executor="local", workers=2, start_method="fork")
    argv = [
        f"--checkpoint={cfg.checkpoint}",
        f"--root={cfg.root}",
        f"--new_root={cfg.new_root}",
        "--device=cpu",
        "--torch_threads=1",
        "--executor=local",
        "--workers=2",
        "--start_method=fork",
    ]
    env = {**os.environ, "PYTHONHASHSEED": str(seed)}
    proc = subprocess.run(
        [sys.executable, "-m", "kisa_lerobot.commands.annotate", *argv],
        env=env,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert _files(tmp_path / "out") == _files(serial)


def _run_as_group_leader(cfg: AnnotateConfig, running: Path) -> None:
    """Run ``cfg`` in its own process group; rank 1 touches ``running`` and then hangs until killed,
    so the kill lands while it runs however fast the machine is."""
    os.setpgrp()  # so the test can kill this run with everything it started
    original = AnnotateShard.__call__

    def hang_on_rank_1(self, rank, world_size):
        if rank == 1:
            running.touch()
            time.sleep(3600)
        return original(self, rank, world_size)

    AnnotateShard.__call__ = hang_on_rank_1  # this forked child's class only
    run(cfg)


def _wait_for_the_lock_to_go(out: Path, deadline: float) -> None:
    while True:
        try:
            with exclusive_output(out):
                return
        except OutputBusyError:
            assert time.monotonic() < deadline, "the killed run's processes kept the output lock"
            time.sleep(0.05)


def test_a_killed_rank_is_rerun_from_datatrove_markers_nothing_lost_or_doubled(
    serial, trained, labelled, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    cfg = _config(trained, labelled, out, executor="local", workers=1, tasks=2)  # ranks 0, 1 in turn
    work = tmp_path / ".out.kisa-work"
    done = work / "logs" / "shards" / "completions"
    started = tmp_path / "rank_1_running"
    child = mp.get_context("fork").Process(target=_run_as_group_leader, args=(cfg, started))
    child.start()
    deadline = time.monotonic() + 900
    while not started.exists():
        assert child.is_alive() and time.monotonic() < deadline, "rank 1 never started"
        time.sleep(0.01)
    os.killpg(child.pid, signal.SIGKILL)  # rank 1 is running now
    child.join()
    _wait_for_the_lock_to_go(out, deadline)  # the group's other processes exit a moment later
    assert sorted(p.name for p in done.iterdir()) == ["00000"]  # rank 0 done, rank 1 not
    assert sorted(p.name for p in (work / "shards").iterdir() if not p.name.startswith(".")) == [
        "shard_00000.parquet"
    ]
    assert not out.exists()

    ranks_run = []
    original = AnnotateShard.__call__

    def spy(self, rank, world_size):
        ranks_run.append(rank)
        return original(self, rank, world_size)

    monkeypatch.setattr(AnnotateShard, "__call__", spy)
    assert run(cfg) == out.resolve()
    assert ranks_run == [1]  # rank 0 was skipped on its completion marker
    assert _files(out) == _files(serial)
