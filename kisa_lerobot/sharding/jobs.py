"""Sharded jobs on datatrove executors: N ranks write shards, one final step writes the output.

LeRobot's own large dataset jobs (``examples/dataset/slurm_compute_rabc.py``) run a datatrove
``PipelineStep`` under ``LocalPipelineExecutor`` or ``SlurmPipelineExecutor``: rank ``r`` of
``world_size`` handles its share of the episodes and writes one shard, and a rank-0 step merges
the shards. ``kisa-annotate`` and ``kisa-convert-calvin`` do the same through ``run_sharded``:

- ``--executor`` unset: one process, no datatrove (the serial path);
- ``--executor=local``: ``LocalPipelineExecutor`` with ``--workers`` processes on this machine;
- ``--executor=slurm``: ``SlurmPipelineExecutor`` submits the ranks as an array job and the merge
  as a job that depends on it (the command returns once both are submitted).

``--tasks`` (default: ``--workers``) is the number of ranks, i.e. shards. Both stages keep their
datatrove logs and completion markers under ``<work_dir>/logs``: a rerun of an interrupted job
skips every rank whose marker exists and reruns the others (a rank writes its shard atomically, so
a killed rank leaves no shard behind). The work folder records the job's settings; a work folder of
a different job is refused rather than mixed in, and one whose merge has completed is started anew.

datatrove is an optional dependency (``pip install 'kisa-lerobot[datatrove]'``).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kisa_lerobot.cli import UserError

EXECUTORS = ("local", "slurm")
JOB_FILE = "job.json"


class ShardingError(UserError, RuntimeError):
    """A sharded job cannot start or finish; the message names the problem and the fix."""


@dataclass
class SlurmConfig:
    """Settings of ``--executor=slurm`` (datatrove's ``SlurmPipelineExecutor``)."""

    partition: str | None = None
    time: str = "24:00:00"  # wall-clock limit of each rank's job
    cpus_per_task: int = 4
    mem_per_cpu_gb: int = 4
    gpus_per_task: int = 0
    qos: str = "normal"
    # shell command that activates the environment on the compute nodes (e.g. "source .venv/bin/activate")
    env_command: str | None = None
    job_name: str = "kisa"
    merge_time: str = "04:00:00"  # wall-clock limit of the merge job


@dataclass
class ShardedJobConfig:
    """The sharding flags every sharded command shares (``--executor --workers --tasks ...``)."""

    # None: one process without datatrove; "local": datatrove's LocalPipelineExecutor; "slurm"
    executor: str | None = None
    workers: int = 1  # processes running at once (local) / array jobs at once (slurm; -1 = no limit)
    tasks: int | None = None  # number of ranks (shards); default: workers
    # shards, datatrove logs and completion markers (default: .<output name>.kisa-work beside the output)
    work_dir: str | None = None
    # how the local executor starts its processes ("forkserver" is datatrove's default; "fork"
    # reuses the parent's imports, which saves each worker the import of torch and LeRobot)
    start_method: str = "forkserver"
    slurm: SlurmConfig = field(default_factory=SlurmConfig)

    @property
    def world_size(self) -> int:
        return int(self.tasks if self.tasks is not None else max(self.workers, 1))

    def check(self) -> None:
        if self.executor is not None and self.executor not in EXECUTORS:
            raise ShardingError(
                f"--executor={self.executor!r} is not one of {EXECUTORS}; leave it out to run in one process."
            )
        if self.executor != "slurm" and self.workers < 1:
            raise ShardingError(f"--workers={self.workers} must be at least 1.")
        if self.world_size < 1:
            raise ShardingError(f"--tasks={self.tasks} must be at least 1.")
        if self.executor == "slurm" and not self.slurm.partition:
            raise ShardingError("--executor=slurm needs --slurm.partition=<partition>.")
        if self.executor is not None:
            try:
                import datatrove  # noqa: F401
            except ImportError:
                raise ShardingError(
                    f"--executor={self.executor} runs on datatrove, which is not installed; install it "
                    "with pip install 'kisa-lerobot[datatrove]' (or pip install datatrove)."
                ) from None


def default_work_dir(output_dir: str | Path, work_dir: str | None) -> Path:
    output_dir = Path(output_dir).expanduser().resolve()
    if work_dir:
        return Path(work_dir).expanduser().resolve()
    return output_dir.parent / f".{output_dir.name}.kisa-work"


def prepare_work_dir(work_dir: Path, job: dict[str, Any]) -> None:
    """Create ``work_dir`` for ``job`` (a JSON-able description of the settings that shape the
    output), or check that an existing one belongs to the same job. A work folder whose merge
    completed is removed first: that job is over, a new run starts from scratch."""
    merge_done = work_dir / "logs" / "merge" / "completions" / "00000"
    if merge_done.is_file():
        shutil.rmtree(work_dir)
    job_file = work_dir / JOB_FILE
    doc = json.loads(json.dumps(job))  # normalised (tuples -> lists) for the comparison
    if job_file.is_file():
        previous = json.loads(job_file.read_text(encoding="utf-8"))
        if previous != doc:
            keys = sorted(k for k in set(previous) | set(doc) if previous.get(k) != doc.get(k))
            raise ShardingError(
                f"{work_dir} holds an interrupted run of a different job (it differs in {keys}); rerun "
                "with the same settings to resume it, or delete that folder to start over."
            )
        return
    if work_dir.exists() and any(work_dir.iterdir()):
        raise ShardingError(
            f"{work_dir} exists but is not a kisa work folder (no {JOB_FILE}); choose another --work_dir."
        )
    work_dir.mkdir(parents=True, exist_ok=True)
    job_file.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def _step(fn: Callable, name: str):
    """A datatrove ``PipelineStep`` that calls ``fn(rank, world_size)``."""
    from kisa_lerobot.sharding.datatrove_step import CallStep

    return CallStep(fn, name)


def run_sharded(
    cfg: ShardedJobConfig,
    shard_fn: Callable[[int, int], None],
    merge_fn: Callable[[int, int], None],
    work_dir: Path,
    name: str,
) -> bool:
    """Run ``shard_fn(rank, world_size)`` for every rank, then ``merge_fn(0, 1)`` once.

    Both callables must pickle (module-level functions or dataclass instances) and be idempotent
    per rank: a rerun after a crash calls them again for the ranks without a completion marker.
    Returns True when the merge has run (local / in-process), False when SLURM jobs were submitted.
    Without an executor the ranks run in this process; a rank whose ``is_done(rank)`` is true is
    skipped (the shard itself is the marker there)."""
    cfg.check()
    if cfg.executor == "slurm":
        submit_slurm(cfg, shard_fn, merge_fn, work_dir, name)
        return False
    run_shards(cfg, shard_fn, work_dir, name)
    run_merge(cfg, merge_fn, work_dir, name)
    return True


def run_shards(
    cfg: ShardedJobConfig, shard_fn: Callable[[int, int], None], work_dir: Path, name: str
) -> None:
    """Every rank of ``cfg.world_size`` that has not completed, in this process (no executor) or on
    datatrove's ``LocalPipelineExecutor`` with ``cfg.workers`` processes."""
    world = cfg.world_size
    if cfg.executor is None:
        done = getattr(shard_fn, "is_done", lambda rank: False)
        for rank in range(world):
            if not done(rank):
                shard_fn(rank, world)
        return
    from datatrove.executor import LocalPipelineExecutor

    logs = work_dir / "logs" / "shards"
    shards = LocalPipelineExecutor(
        [_step(shard_fn, f"{name} shards")],
        tasks=world,
        workers=min(cfg.workers, world),
        logging_dir=str(logs),
        start_method=cfg.start_method,
    )
    shards.run()
    missing = shards.get_incomplete_ranks()
    if missing:
        raise ShardingError(
            f"Ranks {missing} of {name} did not complete (logs in {logs}); rerun the same command to resume them."
        )


def run_merge(cfg: ShardedJobConfig, merge_fn: Callable[[int, int], None], work_dir: Path, name: str) -> None:
    """The final step, once, in this process (through datatrove when an executor is set, so that
    its completion marker records the finished job)."""
    if cfg.executor is None:
        merge_fn(0, 1)
        return
    from datatrove.executor import LocalPipelineExecutor

    merge = LocalPipelineExecutor(
        [_step(merge_fn, f"{name} merge")], tasks=1, workers=1, logging_dir=str(work_dir / "logs" / "merge")
    )
    merge.run()


def submit_slurm(
    cfg: ShardedJobConfig,
    shard_fn: Callable[[int, int], None],
    merge_fn: Callable[[int, int], None],
    work_dir: Path,
    name: str,
) -> None:
    """Submit the ranks as a SLURM array job and the merge as a job depending on it."""
    from datatrove.executor.slurm import SlurmPipelineExecutor

    s = cfg.slurm
    logs = work_dir / "logs"
    common = dict(
        partition=s.partition,
        cpus_per_task=s.cpus_per_task,
        mem_per_cpu_gb=s.mem_per_cpu_gb,
        gpus_per_task=s.gpus_per_task,
        qos=s.qos,
        env_command=s.env_command,
    )
    shards = SlurmPipelineExecutor(
        [_step(shard_fn, f"{name} shards")],
        tasks=cfg.world_size,
        workers=cfg.workers,
        time=s.time,
        job_name=f"{s.job_name}_{name}_shards",
        logging_dir=str(logs / "shards"),
        **common,
    )
    merge = SlurmPipelineExecutor(
        [_step(merge_fn, f"{name} merge")],
        tasks=1,
        workers=1,
        time=s.merge_time,
        job_name=f"{s.job_name}_{name}_merge",
        logging_dir=str(logs / "merge"),
        depends=shards,
        **common,
    )
    merge.run()  # submits the shard array first, then the merge with a dependency on it
