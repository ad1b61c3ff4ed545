"""``kisa-convert-calvin``: CALVIN's raw split -> a LeRobot v3 dataset with ground-truth subtasks.

    kisa-convert-calvin --calvin_dir=calvin/dataset/task_D_D --split=training --output_dir=outputs/calvin/training
    kisa-convert-calvin ... --executor=local --workers=8      # sharded on datatrove (resumable)

How windows become episodes, and the dataset's layout: ``kisa_lerobot.data.calvin``.
"""

import logging

from kisa_lerobot.cli import command
from kisa_lerobot.data.calvin.convert import ConvertCalvinConfig, convert_calvin


@command("kisa-convert-calvin")
def main(cfg: ConvertCalvinConfig) -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    path = convert_calvin(cfg)
    if path is None:
        print(f"SLURM jobs submitted; the dataset appears at {cfg.output_dir} when the merge job ends.")
    else:
        print(f"CALVIN {cfg.split} as a LeRobot dataset: {path}")


if __name__ == "__main__":
    main()
