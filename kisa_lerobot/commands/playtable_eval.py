"""CALVIN's protocol on Playtable for the scripted experts or a random policy (a check of the benchmark).

    python -m kisa_lerobot.commands.playtable_eval --policy=expert --num_chains=1000

The protocol and its batching: ``kisa_lerobot.sim.playtable.evaluation``; trained checkpoints are
evaluated with ``lerobot-eval --env.type=playtable`` or the study (``kisa_lerobot.study.rollout``).
"""

from kisa_lerobot.cli import command
from kisa_lerobot.sim.playtable.evaluation import EvalConfig, run


@command("python -m kisa_lerobot.commands.playtable_eval")
def main(cfg: EvalConfig) -> None:
    result = run(cfg)
    print(result.summary())
    print(
        f"{result.env_steps} env steps in {result.wall_s:.1f} s ({result.env_steps / max(result.wall_s, 1e-9):.0f}/s)"
    )


if __name__ == "__main__":
    main()
