"""kisa-annotate on datatrove's local executor: the serial run's bytes, and a killed rank resumed."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path

import pytest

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


def _run_as_group_leader(cfg: AnnotateConfig) -> None:
    os.setpgrp()  # so the test can kill this run with everything it started
    run(cfg)


def test_a_killed_rank_is_rerun_from_datatrove_markers_nothing_lost_or_doubled(
    serial, trained, labelled, tmp_path, monkeypatch
):
    out = tmp_path / "out"
    cfg = _config(trained, labelled, out, executor="local", workers=1, tasks=2)  # ranks 0, 1 in turn
    work = tmp_path / ".out.kisa-work"
    done = work / "logs" / "shards" / "completions"
    child = mp.get_context("fork").Process(target=_run_as_group_leader, args=(cfg,))
    child.start()
    started = work / "logs" / "shards" / "logs" / "task_00001.log"  # datatrove opens it as rank 1 starts
    deadline = time.monotonic() + 900
    while not started.exists():
        assert child.is_alive() and time.monotonic() < deadline, "rank 1 never started"
        time.sleep(0.01)
    os.killpg(child.pid, signal.SIGKILL)  # rank 1 is running now
    child.join()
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
