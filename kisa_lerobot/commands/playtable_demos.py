"""``kisa-playtable-demos``: Playtable demonstrations with ground-truth keyframes, as LeRobot datasets.

    kisa-playtable-demos --output_dir=outputs/playtable --train_episodes=200 --test_episodes=40

How demos are drawn, sharded and written: ``kisa_lerobot.sim.playtable.demos``.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.sim.playtable.demos import DemoConfig, generate_demos


@command("kisa-playtable-demos")
def main(cfg: DemoConfig) -> None:
    for split, path in generate_demos(cfg).items():
        print(f"{split}: {path}")


if __name__ == "__main__":
    main()
