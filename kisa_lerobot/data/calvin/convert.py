"""CALVIN's raw split -> a LeRobot v3 dataset with ground-truth subtasks (``kisa-convert-calvin``).

    kisa-convert-calvin --calvin_dir=calvin/dataset/task_D_D --split=validation --output_dir=outputs/calvin/validation
    kisa-convert-calvin ... --executor=local --workers=8          # shards on datatrove

The annotated windows are cut into episodes by ``kisa_lerobot.data.calvin.episodes`` (runs of
windows at most ``--max_gap`` frames apart, at most ``--max_subtasks`` per episode, frames between
windows labelled with the following subtask). Each episode becomes one LeRobot episode at CALVIN's
30 Hz: ``observation.images.static`` (200x200) and ``observation.images.gripper`` (84x84) as video,
``observation.state`` = ``robot_obs`` (15), ``observation.environment_state`` = ``scene_obs`` (24),
``action`` = ``rel_actions`` (7); its ``task`` is the chain of its subtasks' instructions (as in
Playtable's demos, so ``kisa-annotate --align_to_task`` can parse it). The ground truth is written
like Playtable's: through ``write_annotated_dataset`` with the 20-skill library of CALVIN's 34
tasks (``keyframe`` / ``skill_index`` / ``skill_confidence`` columns, ``meta/skills.json``,
``language_persistent`` subtask rows), so ``kisa-train`` and ``kisa-eval`` read it unchanged. The
windows behind each episode (CALVIN frame ids, task id, sentence) go to ``meta/calvin_episodes.json``.

Frame files are read one at a time. The episodes are split into ``--tasks`` contiguous chunks of
about equal frames; rank ``r`` writes chunk ``r`` as a LeRobot dataset shard (atomically), and the
final step merges the shards (``lerobot.datasets.dataset_tools.merge_datasets``) and writes the
annotated output (atomically). An interrupted run resumes from the shards that exist (see
``kisa_lerobot.sharding.jobs``). A malformed file stops the run with an error naming it; the output does
not appear and no partial shard is left.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from kisa_lerobot.cli import ConfigError, OutputExistsError
from kisa_lerobot.data.calvin.episodes import (
    CalvinEpisode,
    EpisodePlan,
    balanced_chunks,
    plan_episodes,
)
from kisa_lerobot.data.calvin.raw import (
    EP_START_END_FILE,
    LANG_FILE,
    CalvinFormatError,
    FrameFiles,
    Window,
    read_recordings,
    read_windows,
    split_dir,
)
from kisa_lerobot.data.calvin.vocabulary import ACTION_NAMES, ROBOT_OBS_NAMES, SCENE_OBS_NAMES
from kisa_lerobot.data.dataset_io import VIDEO_BACKEND
from kisa_lerobot.sharding.jobs import (
    ShardedJobConfig,
    ShardingError,
    default_work_dir,
    prepare_work_dir,
    run_sharded,
)

log = logging.getLogger(__name__)
CALVIN_FPS = 30
STATIC_KEY = "observation.images.static"
GRIPPER_KEY = "observation.images.gripper"
EPISODES_META_FILE = "calvin_episodes.json"  # under meta/


@dataclass
class ConvertCalvinConfig(ShardedJobConfig):
    """``kisa-convert-calvin``: one CALVIN split -> a LeRobot dataset with ground-truth subtasks."""

    calvin_dir: str | None = None  # the folder holding CALVIN's training/ and validation/
    split: str = "training"  # training | validation
    output_dir: str | None = None
    repo_id: str | None = None  # default: local/calvin_<split>
    # a window that starts more than this many frames after the previous window's end starts a new
    # episode; the frames in between are labelled with the following subtask
    max_gap: int = 64
    max_subtasks: int = 5  # windows per episode at most (CALVIN's evaluation chains are 5 long)
    min_subtasks: int = 1  # episodes with fewer windows are dropped
    gripper_camera: bool = True
    overwrite: bool = False


def calvin_features(gripper_camera: bool = True) -> dict:
    features = {
        STATIC_KEY: {"dtype": "video", "shape": (200, 200, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (15,), "names": list(ROBOT_OBS_NAMES)},
        "observation.environment_state": {"dtype": "float32", "shape": (24,), "names": list(SCENE_OBS_NAMES)},
        "action": {"dtype": "float32", "shape": (7,), "names": list(ACTION_NAMES)},
    }
    if gripper_camera:
        features[GRIPPER_KEY] = {
            "dtype": "video",
            "shape": (84, 84, 3),
            "names": ["height", "width", "channels"],
        }
    return features


def check_tasks(windows: list[Window], source: Path) -> None:
    """Every window's task must be one of CALVIN's 34 task ids."""
    from kisa_lerobot.data.calvin.vocabulary import TASKS

    for w in windows:
        if w.task not in TASKS:
            raise CalvinFormatError(
                f"{source}: window {w.index} has task {w.task!r}, which is not one of CALVIN's 34 tasks "
                f"{sorted(TASKS)}."
            )


def episode_task(episode: CalvinEpisode) -> str:
    from kisa_lerobot.data.calvin.vocabulary import chain_instruction

    return chain_instruction([w.task for w in episode.windows], "train")


def _episodes_from_json(doc: list[dict]) -> list[CalvinEpisode]:
    return [
        CalvinEpisode(
            int(e["calvin_frames"][0]),
            int(e["calvin_frames"][1]),
            tuple(
                Window(w["annotation_index"], w["start"], w["end"], w["task"], w["ann"]) for w in e["windows"]
            ),
        )
        for e in doc
    ]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass
class WriteShard:
    """Rank ``r``: convert chunk ``r`` of the plan into a LeRobot dataset at ``shards/shard_{r:05d}``."""

    split_dir: str
    work_dir: str
    repo_id: str
    gripper_camera: bool

    def shard_path(self, rank: int) -> Path:
        return Path(self.work_dir) / "shards" / f"shard_{rank:05d}"

    def episodes(self) -> list[CalvinEpisode]:
        return _episodes_from_json(json.loads((Path(self.work_dir) / "plan.json").read_text("utf-8")))

    def chunk(self, rank: int, world_size: int) -> list[CalvinEpisode]:
        eps = self.episodes()
        return [eps[i] for i in balanced_chunks([e.length for e in eps], world_size)[rank]]

    def is_done(self, rank: int) -> bool:
        return self.shard_path(rank).is_dir()

    def __call__(self, rank: int, world_size: int) -> None:
        episodes = self.chunk(rank, world_size)
        path = self.shard_path(rank)
        if not episodes or path.is_dir():
            return
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        files = FrameFiles.detect(Path(self.split_dir), episodes[0].first)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
        try:
            ds = LeRobotDataset.create(
                repo_id=f"{self.repo_id}_{path.name}",
                fps=CALVIN_FPS,
                features=calvin_features(self.gripper_camera),
                root=tmp / "dataset",
                robot_type="franka_panda",
                use_videos=True,
                video_backend=VIDEO_BACKEND,  # decided here, so LeRobot does not probe torchcodec
            )
            bar = tqdm(total=sum(e.length for e in episodes), desc=f"calvin rank {rank}", unit="frame")
            for ep in episodes:
                task = episode_task(ep)
                for frame_id in range(ep.first, ep.last + 1):
                    fr = files.read(frame_id)
                    frame = {
                        STATIC_KEY: fr["rgb_static"],
                        "observation.state": fr["robot_obs"],
                        "observation.environment_state": fr["scene_obs"],
                        "action": fr["rel_actions"],
                        "task": task,
                    }
                    if self.gripper_camera:
                        frame[GRIPPER_KEY] = fr["rgb_gripper"]
                    ds.add_frame(frame)
                    bar.update()
                ds.save_episode()
            bar.close()
            ds.finalize()
            os.replace(tmp / "dataset", path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


@dataclass
class MergeShards:
    """The final step: merge the shards, add the ground truth, write the output atomically."""

    shards: WriteShard
    world_size: int
    output_dir: str
    repo_id: str
    provenance: dict
    overwrite: bool

    def __call__(self, rank: int = 0, world_size: int = 1) -> None:
        import av
        from lerobot.datasets.dataset_tools import merge_datasets

        from kisa_lerobot.data import EpisodeAnnotation, open_dataset, write_annotated_dataset
        from kisa_lerobot.data.backend_probe import quiet_backend_probe
        from kisa_lerobot.data.calvin.vocabulary import skill_index_of_task, skill_library
        from kisa_lerobot.data.ffmpeg_log import ffmpeg_log_level
        from kisa_lerobot.data.writer import default_provenance

        episodes = self.shards.episodes()
        chunks = balanced_chunks([e.length for e in episodes], self.world_size)
        ranks = [r for r in range(self.world_size) if len(chunks[r])]
        missing = [r for r in ranks if not self.shards.is_done(r)]
        if missing:
            raise ShardingError(
                f"Shards of ranks {missing} are missing under {Path(self.shards.work_dir) / 'shards'}; rerun "
                "the same command to convert them."
            )
        sources = [
            open_dataset(f"{self.repo_id}_{self.shards.shard_path(r).name}", root=self.shards.shard_path(r))
            for r in ranks
        ]
        merged_dir = Path(self.shards.work_dir) / "merged"
        shutil.rmtree(merged_dir, ignore_errors=True)
        # merge_datasets reopens the copies without a video backend, and concatenates their videos
        with quiet_backend_probe(), ffmpeg_log_level(av.logging.ERROR):
            merge_datasets(sources, output_repo_id=self.repo_id, output_dir=merged_dir)
        merged = open_dataset(self.repo_id, root=merged_dir)
        lengths = [int(merged.meta.episodes[i]["length"]) for i in range(merged.meta.total_episodes)]
        if lengths != [e.length for e in episodes]:
            raise ShardingError(
                f"The merged shards hold {len(lengths)} episodes that do not match the plan's "
                f"{len(episodes)}; delete {self.shards.work_dir} and convert again."
            )
        annotations = {
            i: EpisodeAnnotation.from_keyframes(
                i, ep.length, ep.keyframes, [skill_index_of_task(w.task) for w in ep.windows]
            )
            for i, ep in enumerate(episodes)
        }
        summaries = [{"episode_index": i, **ep.summary()} for i, ep in enumerate(episodes)]
        write_annotated_dataset(
            merged,
            annotations,
            skill_library(),
            self.output_dir,
            repo_id=self.repo_id,
            provenance=default_provenance(**self.provenance),
            overwrite=self.overwrite,
            extra_meta_files={EPISODES_META_FILE: json.dumps(summaries, indent=1) + "\n"},
        )
        shutil.rmtree(merged_dir, ignore_errors=True)
        shutil.rmtree(Path(self.shards.work_dir) / "shards", ignore_errors=True)


def plan_split(cfg: ConvertCalvinConfig) -> tuple[Path, EpisodePlan]:
    """Read and check the split's index files and cut its windows into episodes."""
    if not cfg.calvin_dir:
        raise CalvinFormatError(
            "--calvin_dir is required: the folder holding CALVIN's training/ and validation/."
        )
    split = split_dir(cfg.calvin_dir, cfg.split)
    recordings = read_recordings(split)
    windows = read_windows(split)
    check_tasks(windows, split / LANG_FILE)
    plan = plan_episodes(
        windows, recordings, cfg.max_gap, cfg.max_subtasks, cfg.min_subtasks, source=str(split / LANG_FILE)
    )
    if not plan.episodes:
        raise CalvinFormatError(
            f"{split / LANG_FILE}: no episode has at least --min_subtasks={cfg.min_subtasks} windows."
        )
    return split, plan


def convert_calvin(cfg: ConvertCalvinConfig) -> Path | None:
    """The whole command; returns the output path (None when SLURM jobs were submitted)."""
    cfg.check()
    if not cfg.output_dir:
        raise ConfigError("--output_dir is required: where the LeRobot dataset is written.")
    output_dir = Path(cfg.output_dir).expanduser().resolve()
    if output_dir.exists() and not cfg.overwrite:
        raise OutputExistsError(
            f"{output_dir} already exists; choose another output_dir or pass --overwrite=true."
        )
    split, plan = plan_split(cfg)
    log.info(
        "%s: %d episodes, %d frames, %d windows (%d dropped: same end frame as the previous; %d in "
        "episodes shorter than --min_subtasks)",
        split,
        len(plan.episodes),
        plan.total_frames,
        sum(len(e.windows) for e in plan.episodes),
        plan.dropped_same_end,
        plan.dropped_short,
    )
    files = FrameFiles.detect(split, plan.episodes[0].first)
    files.read(plan.episodes[0].first)  # a systematic format problem shows before any work starts
    repo_id = cfg.repo_id or f"local/calvin_{cfg.split}"
    world = cfg.world_size
    work_dir = default_work_dir(output_dir, cfg.work_dir)
    job = {
        "command": "kisa-convert-calvin",
        "split_dir": str(split.resolve()),
        "annotations_sha256": _sha256(split / LANG_FILE),
        "recordings_sha256": _sha256(split / EP_START_END_FILE),
        "plan": plan.settings,
        "tasks": world,
        "repo_id": repo_id,
        "gripper_camera": cfg.gripper_camera,
        "output_dir": str(output_dir),
    }
    prepare_work_dir(work_dir, job)
    plan_doc = [e.summary() for e in plan.episodes]
    plan_file = work_dir / "plan.json"
    if not plan_file.is_file():
        tmp = plan_file.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(plan_doc) + "\n", encoding="utf-8")
        os.replace(tmp, plan_file)
    shards = WriteShard(str(split.resolve()), str(work_dir), repo_id, cfg.gripper_camera)
    provenance = {
        "annotator": "calvin-ground-truth",
        "parameters": {
            "split": cfg.split,
            "calvin_dir": str(Path(cfg.calvin_dir).expanduser().resolve()),
            **plan.settings,
            "windows": sum(len(e.windows) for e in plan.episodes),
            "dropped_same_end": plan.dropped_same_end,
            "dropped_short": plan.dropped_short,
        },
    }
    merge = MergeShards(shards, world, str(output_dir), repo_id, provenance, cfg.overwrite)
    if not run_sharded(cfg, shards, merge, work_dir, "calvin"):
        return None
    shutil.rmtree(work_dir, ignore_errors=True)
    return output_dir
