"""``kisa-annotate``: unlabelled LeRobot dataset in, annotated LeRobot dataset out.

    python -m kisa_lerobot.annotate --checkpoint=outputs/kisa/checkpoint \\
        --dataset_root=path/to/dataset --output_dir=outputs/annotated [--push_to_hub=true --repo_id=user/name]

Keyframes, per-frame skills and confidence are added as columns, the library and provenance as
``meta/skills.json``, and LeRobot-native ``language_persistent`` subtask rows (see
``kisa_lerobot.data.writer``). Episodes are streamed one at a time. ``--align_to_task=true``: where each
episode's task lists its subtasks ("open the drawer, then turn on the green led"), the segments are
those skills in that order and KISA only places their boundaries.
"""

from dataclasses import dataclass
from pathlib import Path

from kisa_lerobot.cli import ConfigError, OutputExistsError, command


@dataclass
class AnnotateConfig:
    checkpoint: str = "outputs/kisa/checkpoint"
    dataset_root: str | None = None  # local dataset folder (offline); or dataset_repo_id for the hub
    dataset_repo_id: str | None = None
    output_dir: str = "outputs/kisa/annotated"
    repo_id: str | None = None  # repo id of the new dataset (default: <source>_annotated)
    # default: the checkpoint's camera(s); another dataset's keys for the same views, joined with '+'
    camera_key: str | None = None
    skill_library: str | None = None  # optional JSON library; must equal the checkpoint's
    # segments follow the skills each episode's task string names, in order (a chain of library
    # skills joined by task_separator), placed by the chain alignment instead of confidence peaks
    align_to_task: bool = False
    task_separator: str = ", then "
    cache_dir: str | None = None
    overwrite: bool = False
    push_to_hub: bool = False
    private: bool = False
    device: str = "auto"


def run(cfg: AnnotateConfig) -> Path:
    # every check that needs no model comes first, before torch and LeRobot are even imported
    output_dir = Path(cfg.output_dir)
    if output_dir.exists() and not cfg.overwrite:
        raise OutputExistsError(
            f"{output_dir} already exists; choose another output_dir or pass --overwrite=true."
        )
    if cfg.push_to_hub and not cfg.repo_id:
        raise ConfigError("--push_to_hub=true needs --repo_id=<user>/<name> for the annotated dataset.")
    from kisa_lerobot.data import SkillLibrary
    from kisa_lerobot.data.dataset_io import read_local_info

    if cfg.dataset_root is not None:
        read_local_info(cfg.dataset_root)
    library = SkillLibrary.load(cfg.skill_library) if cfg.skill_library else None  # bad file: fail first

    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.pipeline.annotator import KisaAnnotator

    annotator = KisaAnnotator.from_pretrained(cfg.checkpoint, device=cfg.device)
    dataset = open_dataset(cfg.dataset_repo_id, root=cfg.dataset_root)
    return annotator.annotate_dataset(
        dataset,
        output_dir,
        camera_key=cfg.camera_key,
        repo_id=cfg.repo_id,
        overwrite=cfg.overwrite,
        cache_dir=cfg.cache_dir,
        push_to_hub=cfg.push_to_hub,
        private=cfg.private,
        skill_library=library,
        align_to_task=cfg.align_to_task,
        task_separator=cfg.task_separator,
    )


@command("kisa-annotate")
def main(cfg: AnnotateConfig) -> None:
    path = run(cfg)
    print(f"annotated dataset: {path}")
    if cfg.push_to_hub:
        print(f"pushed as {cfg.repo_id}")


if __name__ == "__main__":
    main()
