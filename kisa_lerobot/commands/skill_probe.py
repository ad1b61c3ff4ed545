"""How often a LISA checkpoint's high level picks the right first skill of unseen Playtable chains.

    python -m kisa_lerobot.commands.skill_probe --checkpoint=<run>/checkpoints/last/pretrained_model

Why the probe exists and what it counts: ``kisa_lerobot.study.skill_probe``.
"""

from kisa_lerobot.cli import command
from kisa_lerobot.study.skill_probe import SkillProbeConfig, probe


@command("python -m kisa_lerobot.commands.skill_probe")
def main(cfg: SkillProbeConfig) -> None:
    result = probe(cfg)
    print(f"first-skill accuracy {result['accuracy']:.3f} over {result['num_chains']} chains")
    for task, (h, n) in result["per_task"].items():
        print(f"  {task}: {h}/{n}")


if __name__ == "__main__":
    main()
