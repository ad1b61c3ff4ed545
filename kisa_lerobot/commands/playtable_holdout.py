"""One Playtable training split from existing ones, without the episodes holding held-out compositions.

    python -m kisa_lerobot.commands.playtable_holdout --sources='[a/train,b/train]' --compositions=l2 \\
        --output_dir=outputs/playtable_heldout/train

Why and how: ``kisa_lerobot.sim.playtable.splits.hold_out_compositions``.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.sim.playtable.splits import HoldOutConfig, hold_out_compositions


@command("python -m kisa_lerobot.commands.playtable_holdout")
def main(cfg: HoldOutConfig) -> None:
    res = hold_out_compositions(cfg)
    print(
        f"{res['output_dir']}: {res['kept']} episodes kept, {res['dropped']} dropped (held-out compositions)"
    )


if __name__ == "__main__":
    main()
