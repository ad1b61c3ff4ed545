"""``kisa-annotate``: unlabelled LeRobot dataset in, annotated LeRobot dataset out.

    kisa-annotate --checkpoint=outputs/kisa/checkpoint --root=path/to/dataset \\
        --new_root=outputs/annotated [--new_repo_id=user/name --push_to_hub=true] [--episodes='[0,3]']

The flags and what the job does: ``kisa_lerobot.pipeline.annotate_job``.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.pipeline.annotate_job import AnnotateConfig, output_paths, run


@command("kisa-annotate")
def main(cfg: AnnotateConfig) -> None:
    path = run(cfg)
    if path is None:
        print(
            f"SLURM jobs submitted; the annotated dataset appears at {output_paths(cfg)[1]} when the merge ends."
        )
        return
    print(f"annotated dataset: {path}")
    if cfg.push_to_hub:
        print(f"pushed as {output_paths(cfg)[0]}")


if __name__ == "__main__":
    main()
