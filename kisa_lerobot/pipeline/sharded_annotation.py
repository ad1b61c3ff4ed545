"""``kisa-annotate --executor=local|slurm --workers=N``: KISA over a dataset's episodes in shards.

Rank ``r`` of ``world_size`` annotates episodes ``r::world_size`` of those asked for (all, or
``--episodes``; LeRobot's own sharding rule in ``examples/dataset/slurm_compute_rabc.py``) and writes ONE parquet shard keyed by
``episode_index`` / ``frame_index``: the per-frame ``keyframe`` / ``skill_index`` /
``skill_confidence`` and the frame's segment number, so the episode's ``EpisodeAnnotation`` is
rebuilt exactly. The final step checks that the shards cover every frame of those episodes exactly
once, rebuilds the annotations and writes the new dataset in one pass through the serial path's
``KisaAnnotator.write_annotations`` (the same writer, provenance and atomic output), so the result
is the serial run's, byte for byte. A shard is written beside and renamed, so a killed rank leaves
none; the rerun redoes only the ranks without a datatrove completion marker.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kisa_lerobot.sharding.jobs import (
    ShardingError,
    default_work_dir,
    prepare_work_dir,
    run_sharded,
)

TIMING_KEY = b"kisa_timing"
SHARD_COLUMNS = ("episode_index", "frame_index", "segment", "keyframe", "skill_index", "skill_confidence")


@dataclass
class AnnotateShard:
    """Rank ``r``: annotate episodes ``r::world_size`` of ``episodes`` (None: all) and write
    ``shards/shard_{r:05d}.parquet``."""

    checkpoint: str
    repo_id: str | None
    root: str | None
    episodes: list[int] | None
    camera_key: str | None
    cache_dir: str | None
    align_to_task: bool
    task_separator: str
    device: str
    work_dir: str
    torch_threads: int | None = None
    refine: bool = True

    def shard_path(self, rank: int) -> Path:
        return Path(self.work_dir) / "shards" / f"shard_{rank:05d}.parquet"

    def is_done(self, rank: int) -> bool:
        return self.shard_path(rank).is_file()

    def open_dataset(self):
        from kisa_lerobot.data import open_dataset

        return open_dataset(self.repo_id, root=self.root)

    def wanted(self, dataset) -> list[int]:
        """The episodes of the whole job, in order."""
        return list(range(int(dataset.meta.total_episodes))) if self.episodes is None else self.episodes

    def __call__(self, rank: int, world_size: int) -> None:
        path = self.shard_path(rank)
        if path.is_file():  # killed between the rename and datatrove's completion marker
            return
        wall0, cpu0 = time.perf_counter(), time.process_time()
        import pyarrow as pa
        import pyarrow.parquet as pq
        import torch

        from kisa_lerobot.pipeline.annotator import KisaAnnotator

        if self.torch_threads:
            torch.set_num_threads(self.torch_threads)
        path.parent.mkdir(parents=True, exist_ok=True)
        for stale in path.parent.glob(f".{path.name}.tmp-*"):  # left by a killed run of this rank
            stale.unlink(missing_ok=True)
        annotator = KisaAnnotator.from_pretrained(self.checkpoint, device=self.device, refine=self.refine)
        dataset = self.open_dataset()
        _ = annotator.vision_encoder  # built now, so that start-up and work are timed apart
        cpu_ready = time.process_time()
        mine = self.wanted(dataset)[rank::world_size]
        columns: dict[str, list[np.ndarray]] = {c: [] for c in SHARD_COLUMNS}
        if mine:
            for ep, result in annotator.annotate_episodes(
                dataset,
                self.camera_key,
                self.cache_dir,
                episodes=mine,
                align_to_task=self.align_to_task,
                task_separator=self.task_separator,
            ):
                ann = result.to_episode_annotation(ep)
                segment = np.zeros(ann.length, dtype=np.int32)
                for k, seg in enumerate(ann.segments):
                    segment[seg.start : seg.end + 1] = k
                columns["episode_index"].append(np.full(ann.length, ep, dtype=np.int64))
                columns["frame_index"].append(np.arange(ann.length, dtype=np.int64))
                columns["segment"].append(segment)
                columns["keyframe"].append(ann.keyframe_mask())
                columns["skill_index"].append(np.asarray(ann.skill_index, dtype=np.int64))
                columns["skill_confidence"].append(np.asarray(ann.confidence, dtype=np.float32))
        dtypes = {"segment": np.int32, "keyframe": bool, "skill_confidence": np.float32}
        table = pa.table(
            {
                c: np.concatenate(v) if v else np.zeros(0, dtype=dtypes.get(c, np.int64))
                for c, v in columns.items()
            }
        )
        # this rank's CPU seconds (all threads; start-up = imports, checkpoint, dataset, encoder) and
        # wall seconds, for the logs and benchmarks/bench_annotate.py
        timing = {
            "startup_cpu_s": cpu_ready - cpu0,
            "annotate_cpu_s": time.process_time() - cpu_ready,
            "wall_s": time.perf_counter() - wall0,
            "episodes": len(mine),
        }
        table = table.replace_schema_metadata({TIMING_KEY: json.dumps(timing)})
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
        os.close(fd)
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, path)
        finally:
            Path(tmp).unlink(missing_ok=True)


def shard_timing(path: Path) -> dict:
    """The timing a rank stored with its shard (see ``AnnotateShard``)."""
    import pyarrow.parquet as pq

    return json.loads(pq.read_schema(path).metadata[TIMING_KEY])


def read_shards(shards: AnnotateShard, world_size: int, dataset) -> dict:
    """The annotations of the job's episodes from the ``world_size`` shards; an error if a shard is
    missing or the shards do not cover each episode's frames exactly once."""
    import pandas as pd

    from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment

    missing = [r for r in range(world_size) if not shards.is_done(r)]
    if missing:
        raise ShardingError(
            f"Shards of ranks {missing} are missing under {Path(shards.work_dir) / 'shards'}; rerun the same "
            "command to annotate them."
        )
    df = pd.concat([pd.read_parquet(shards.shard_path(r)) for r in range(world_size)], ignore_index=True)
    df = df.sort_values(["episode_index", "frame_index"], kind="stable")
    if df.duplicated(["episode_index", "frame_index"]).any():
        raise ShardingError(
            f"Frames annotated twice in {Path(shards.work_dir) / 'shards'}; delete it and rerun."
        )
    out = {}
    groups = dict(iter(df.groupby("episode_index", sort=True)))
    if set(groups) - set(shards.wanted(dataset)):
        raise ShardingError(
            f"The shards in {Path(shards.work_dir) / 'shards'} hold episodes this job did not ask for; "
            "delete that folder and rerun."
        )
    for ep in shards.wanted(dataset):
        length = int(dataset.meta.episodes[ep]["length"])
        g = groups.get(ep)
        if g is None or not np.array_equal(g["frame_index"].to_numpy(), np.arange(length)):
            raise ShardingError(
                f"The shards in {Path(shards.work_dir) / 'shards'} do not hold every frame of episode {ep}; "
                "delete that folder and rerun."
            )
        seg_ids, skills = g["segment"].to_numpy(), g["skill_index"].to_numpy()
        starts = np.flatnonzero(np.diff(seg_ids, prepend=-1))
        ends = [*(starts[1:] - 1).tolist(), length - 1]
        segments = [Segment(int(a), int(b), int(skills[a])) for a, b in zip(starts, ends, strict=True)]
        out[ep] = EpisodeAnnotation.from_segments(
            ep,
            length,
            segments,
            keyframes=np.flatnonzero(g["keyframe"].to_numpy()),
            confidence=g["skill_confidence"].to_numpy(dtype=np.float32),
        )
    return out


@dataclass
class MergeShards:
    """The final step: read the shards and write the annotated dataset (and push it if asked)."""

    shards: AnnotateShard
    world_size: int
    output_dir: str
    new_repo_id: str | None
    overwrite: bool
    keep_subtasks: bool = False
    push_to_hub: bool = False
    private: bool = False

    def __call__(self, rank: int = 0, world_size: int = 1) -> None:
        from kisa_lerobot.pipeline.annotator import KisaAnnotator

        dataset = self.shards.open_dataset()
        annotations = read_shards(self.shards, self.world_size, dataset)
        annotator = KisaAnnotator.from_pretrained(
            self.shards.checkpoint, device="cpu", refine=self.shards.refine
        )
        annotator.write_annotations(
            dataset,
            annotations,
            self.output_dir,
            camera_key=self.shards.camera_key,
            repo_id=self.new_repo_id,
            overwrite=self.overwrite,
            align_to_task=self.shards.align_to_task,
            task_separator=self.shards.task_separator,
            episodes=self.shards.episodes,
            keep_subtasks=self.keep_subtasks,
            push_to_hub=self.push_to_hub,
            private=self.private,
        )


def annotate_sharded(cfg, library, new_repo_id: str, output_dir: Path) -> Path | None:
    """``kisa-annotate`` with ``--executor`` set (``cfg`` is an ``AnnotateConfig`` whose flags
    ``kisa_lerobot.pipeline.annotate_job.run`` has checked). Every check the serial path makes before decoding
    runs here, before any rank starts. Returns the output path, or None once SLURM jobs are
    submitted."""
    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.pipeline.annotator import KisaAnnotator, selected_episodes
    from kisa_lerobot.pipeline.checkpoint import check_library

    output_dir = Path(output_dir).expanduser().resolve()
    annotator = KisaAnnotator.from_pretrained(cfg.checkpoint, device="cpu")
    check_library(annotator.library, library)
    dataset = open_dataset(cfg.repo_id, root=cfg.root)
    camera_key = cfg.camera_key or annotator.checkpoint.camera_key
    episodes = selected_episodes(dataset, cfg.episodes)
    wanted = list(range(int(dataset.meta.total_episodes))) if episodes is None else episodes
    annotator.check_episodes(dataset, camera_key, wanted, cfg.align_to_task, cfg.task_separator)
    world = cfg.world_size
    work_dir = default_work_dir(output_dir, cfg.work_dir)
    root = None if cfg.root is None else str(Path(cfg.root).expanduser().resolve())
    # each rank uses --torch_threads (as the serial run does); unset, a local rank keeps torch's
    # default, like a serial run, and a SLURM rank uses the CPUs it was given
    threads = cfg.torch_threads or (cfg.slurm.cpus_per_task if cfg.executor == "slurm" else None)
    prepare_work_dir(
        work_dir,
        {  # what shapes the shards: a rerun with other values must not reuse them
            "command": "kisa-annotate",
            "checkpoint_sha256": annotator.checkpoint.sha256,
            "dataset": root or cfg.repo_id,
            "episodes": "all" if episodes is None else episodes,
            "frames": int(dataset.meta.total_frames),
            "camera_key": camera_key,
            "align_to_task": cfg.align_to_task,
            "task_separator": cfg.task_separator,
            "refine": cfg.refine,
            "tasks": world,
            "torch_threads": threads,
            "output_dir": str(output_dir),
        },
    )
    shards = AnnotateShard(
        str(Path(cfg.checkpoint).expanduser().resolve()),
        cfg.repo_id,
        root,
        episodes,
        camera_key,
        None if cfg.cache_dir is None else str(Path(cfg.cache_dir).expanduser().resolve()),
        cfg.align_to_task,
        cfg.task_separator,
        cfg.device,
        str(work_dir),
        threads,
        cfg.refine,
    )
    merge = MergeShards(
        shards,
        world,
        str(output_dir),
        new_repo_id,
        cfg.overwrite,
        cfg.keep_subtasks,
        cfg.push_to_hub,
        cfg.private,
    )
    if not run_sharded(cfg, shards, merge, work_dir, "annotate"):
        return None
    shutil.rmtree(work_dir, ignore_errors=True)
    return output_dir
