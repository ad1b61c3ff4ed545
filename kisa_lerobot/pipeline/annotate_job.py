"""A ``kisa-annotate`` job: its flags, the checks that need no model, then the serial or sharded run.

    kisa-annotate --checkpoint=outputs/kisa/checkpoint --root=path/to/dataset \\
        --new_root=outputs/annotated [--new_repo_id=user/name --push_to_hub=true] [--episodes='[0,3]']

The dataset flags are ``lerobot-edit-dataset``'s: ``--repo_id`` / ``--root`` name the source (a hub id,
a local folder, or both), ``--new_repo_id`` / ``--new_root`` the annotated copy (default
``<repo_id>_annotated`` in ``$HF_LEROBOT_HOME``, as LeRobot's edit tools do), ``--push_to_hub``
uploads it. (Before this naming ``--dataset_root`` / ``--output_dir`` / ``--repo_id`` meant source,
output and new id; ``--repo_id`` now names the source, so the old names are gone, not aliased.)

Keyframes, per-frame skills and confidence are added as columns, the library and provenance as
``meta/skills.json``, and LeRobot-native ``language_persistent`` subtask rows (see
``kisa_lerobot.data.writer``): every row of another style the source carries (plan, memory, vqa,
...) and its ``language_events`` are kept; its subtask rows are replaced, or kept with
``--keep_subtasks=true`` (KISA's labels are then in the columns only). ``--episodes`` annotates those
episodes; the others are copied as the source has them. Episodes are streamed one at a time.
``--align_to_task=true``: where each episode's task lists its subtasks ("open the drawer, then turn on
the green led"), the segments are those skills in that order and KISA only places their boundaries.
Otherwise the checkpoint's offline refiner, when it has one, reads each whole episode to place the
keyframes and name the segments; ``--refine=false`` uses KISA's causal confidence peaks alone.

``--executor=local --workers=N`` (or ``--executor=slurm --slurm.partition=P``) shards the episodes
over datatrove (``kisa_lerobot.pipeline.sharded_annotation``); the output is the serial run's.
The command itself is ``kisa_lerobot.commands.annotate``.
"""

from dataclasses import dataclass
from pathlib import Path

from kisa_lerobot.cli import ConfigError, OutputExistsError
from kisa_lerobot.sharding.jobs import ShardedJobConfig


@dataclass
class AnnotateConfig(ShardedJobConfig):
    checkpoint: str = "outputs/kisa/checkpoint"
    # the source dataset: its hub repo id and / or its local folder (meta/, data/, videos/); without
    # root, LeRobot looks in $HF_LEROBOT_HOME/<repo_id> and downloads it there when missing
    repo_id: str | None = None
    root: str | None = None
    # the annotated copy: its repo id (default <repo_id>_annotated; local/<folder>_annotated for a
    # source given by root only) and its folder (default $HF_LEROBOT_HOME/<new_repo_id>)
    new_repo_id: str | None = None
    new_root: str | None = None
    push_to_hub: bool = False  # upload the copy to the hub as new_repo_id
    private: bool = False
    # annotate only these episodes (e.g. '[0,3,7]'); the others are copied as the source has them
    episodes: list[int] | None = None
    # keep the source's language_persistent subtask rows instead of writing KISA's (rows of other
    # styles are always kept); KISA's labels are then in the keyframe / skill columns only
    keep_subtasks: bool = False
    # default: the checkpoint's camera(s); another dataset's keys for the same views, joined with '+'
    camera_key: str | None = None
    skill_library: str | None = None  # optional JSON library; must equal the checkpoint's
    # segments follow the skills each episode's task string names, in order (a chain of library
    # skills joined by task_separator), placed by the chain alignment instead of confidence peaks
    align_to_task: bool = False
    task_separator: str = ", then "
    # without align_to_task: the checkpoint's offline refiner (reads the whole episode) places the
    # keyframes and names the segments; false = KISA's causal confidence peaks (the paper's inference)
    refine: bool = True
    cache_dir: str | None = None
    overwrite: bool = False
    device: str = "auto"
    # CPU threads of torch (default: torch's own, all cores). Float sums depend on the thread
    # count, so a sharded run equals the serial run byte for byte when both use the same value
    torch_threads: int | None = None


def source_repo_id(cfg: AnnotateConfig) -> str:
    """The source's repo id: ``--repo_id``, or ``local/<folder>`` for a source given by root only."""
    return cfg.repo_id or f"local/{Path(cfg.root).name}"


def output_paths(cfg: AnnotateConfig) -> tuple[str, Path]:
    """(new repo id, new root) with lerobot-edit-dataset's defaults."""
    new_repo_id = cfg.new_repo_id or f"{source_repo_id(cfg)}_annotated"
    if cfg.new_root is not None:
        return new_repo_id, Path(cfg.new_root)
    from lerobot.utils.constants import HF_LEROBOT_HOME

    return new_repo_id, HF_LEROBOT_HOME / new_repo_id


def run(cfg: AnnotateConfig) -> Path | None:
    # every check that needs no model comes first, before torch and LeRobot are even imported
    if cfg.root is None and cfg.repo_id is None:
        raise ConfigError(
            "No source dataset: pass --root=<folder with meta/, data/, videos/> or --repo_id=<user>/<name>."
        )
    if cfg.push_to_hub and not (cfg.new_repo_id or cfg.repo_id):
        raise ConfigError(
            "--push_to_hub=true needs the hub id of the annotated copy: pass --new_repo_id=<user>/<name>."
        )
    if cfg.episodes is not None and not cfg.episodes:
        raise ConfigError("--episodes is empty; list the episodes to annotate, or leave it out for all.")
    cfg.check()  # the sharding flags
    new_repo_id, output_dir = output_paths(cfg)
    from kisa_lerobot.data.output_lock import exclusive_output

    with exclusive_output(output_dir):  # a second run for the same --new_root refuses (SLURM: submission)
        return _run_locked(cfg, new_repo_id, output_dir)


def _run_locked(cfg: AnnotateConfig, new_repo_id: str, output_dir: Path) -> Path | None:
    if output_dir.exists() and not cfg.overwrite:
        raise OutputExistsError(
            f"{output_dir} already exists; choose another --new_root or pass --overwrite=true to replace it."
        )
    from kisa_lerobot.data import SkillLibrary
    from kisa_lerobot.data.dataset_io import read_local_info

    if cfg.root is not None:
        read_local_info(cfg.root)
    library = SkillLibrary.load(cfg.skill_library) if cfg.skill_library else None  # bad file: fail first

    if cfg.executor is not None:
        from kisa_lerobot.pipeline.sharded_annotation import annotate_sharded

        return annotate_sharded(cfg, library, new_repo_id, output_dir)

    import torch

    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.pipeline.annotator import KisaAnnotator

    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    annotator = KisaAnnotator.from_pretrained(cfg.checkpoint, device=cfg.device, refine=cfg.refine)
    dataset = open_dataset(cfg.repo_id, root=cfg.root)
    return annotator.annotate_dataset(
        dataset,
        output_dir,
        camera_key=cfg.camera_key,
        repo_id=new_repo_id,
        overwrite=cfg.overwrite,
        cache_dir=cfg.cache_dir,
        push_to_hub=cfg.push_to_hub,
        private=cfg.private,
        skill_library=library,
        align_to_task=cfg.align_to_task,
        task_separator=cfg.task_separator,
        episodes=cfg.episodes,
        keep_subtasks=cfg.keep_subtasks,
    )
