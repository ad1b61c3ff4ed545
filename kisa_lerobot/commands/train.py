"""``kisa-train``: train KISA's temporal module on a LeRobot dataset with ground-truth annotations.

    kisa-train --dataset_root=outputs/playtable_demos/train \\
        --output_dir=outputs/kisa/checkpoint --loop.steps=2000 --loop.batch_size=32

    accelerate launch --multi_gpu --num_processes=4 $(which kisa-train) ...   # data-parallel (GPUs; gloo on CPU)

The logic lives in ``kisa_lerobot.pipeline.training``; this module only parses the draccus config.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.pipeline.training import TrainConfig, run_training, summarize


@command("kisa-train")
def main(cfg: TrainConfig) -> None:
    result = run_training(cfg)
    if not result.main:  # another process of an accelerate launch: the main one reports
        return
    print(summarize(result))
    print(f"checkpoint: {cfg.output_dir} (sha256 {result.checkpoint.sha256})")


if __name__ == "__main__":
    main()
