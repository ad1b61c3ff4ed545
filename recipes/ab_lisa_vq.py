"""A/B of LISA's skill discovery (issue 19): which of its settings keep VQ-LISA below LCBC.

    bash .ci/uv run python recipes/ab_lisa_vq.py --preset quick
    bash .ci/uv run python recipes/ab_lisa_vq.py --preset quick --arms='[default,before_fix]' --eval_chains=50

Each arm is VQ-LISA (``--policy.skill_source=vq``) with one setting changed from the policy's
defaults, or the settings LISA had before the skill-discovery fix (``before_fix``). The study's
stages run in the same ``output_dir`` (demos, evaluation chains, the policy data: a finished
``train_lisa_kisa.py`` run with the same flags is reused, nothing is generated twice); every arm is
trained once per policy seed with ``lerobot-train`` and evaluated on the study's chains in its
instruction modes, with LCBC (the study's own runs) as the reference. Stages resume and refuse to
mix configs, like the study's. Writes ``<output_dir>/ab_lisa_vq/results.{md,csv,png}``, with each
arm's skill-code perplexity at the end of training (how many of the codes it uses).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # everything is local; never wait on the hub

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import ConfigError, command  # noqa: E402
from kisa_lerobot.study.ab import Arm  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402

# arm -> lerobot-train flags; every arm but before_fix changes one hypothesis of issue 19
ARMS: dict[str, Arm] = {
    "default": Arm(),
    # the code trained from the sample's own window truncated at the decision (a shorter history at
    # another position than at rollout); 'all' positions need rollout's context, so governed ones
    "window_context": Arm(("--policy.skill_context=window", "--policy.vq_bc_positions=governed")),
    # behaviour cloning on the positions from the current decision on only
    "governed_positions": Arm(("--policy.vq_bc_positions=governed",)),
    # the rotation trick instead of the straight-through estimator
    "rotation_trick": Arm(("--policy.vq_estimator=rotation",)),
    # LCBC's depth for the low level (LISA's default: 1 layer)
    "two_layers": Arm(("--policy.policy_layers=2",)),
    # the low level also reads the instruction, not only the 20-code bottleneck
    "instruction_in_low_level": Arm(("--policy.low_level_instruction=true",)),
    "before_fix": Arm(
        (
            "--policy.skill_context=window",
            "--policy.vq_bc_positions=governed",
            "--policy.vq_estimator=rotation",
        )
    ),
}


@dataclass
class ABConfig(StudyConfig):
    arms: list[str] = field(default_factory=lambda: list(ARMS))
    """The arms to train (names of ``ARMS``), in the table's order."""


def last_perplexity(train_log) -> float | None:
    """The last ``code_perplexity`` that lerobot-train logged for a run (None when it logged none)."""
    import re
    from pathlib import Path

    path = Path(train_log)
    if not path.is_file():
        return None
    found = re.findall(r"code_perplexity[:=]\s*([0-9.]+)", path.read_text(encoding="utf-8", errors="replace"))
    return float(found[-1]) if found else None


def run_ab(cfg: ABConfig) -> dict:
    import json
    from dataclasses import replace
    from pathlib import Path

    from kisa_lerobot.study import pipeline as study
    from kisa_lerobot.study.ab import arm_runs
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.policy_data import stage_policy_data
    from kisa_lerobot.study.policy_training import METHOD_LABELS
    from kisa_lerobot.study.results import bar_plot, markdown_table, summarise_methods, write_csv

    unknown = [a for a in cfg.arms if a not in ARMS]
    if unknown or not cfg.arms:
        raise ConfigError(f"--arms must be a non-empty list of {list(ARMS)}, got {cfg.arms}.")
    r = resolve(replace(cfg, methods=["lcbc", "lisa"]))  # the policy data these two train on, no KISA
    root = Path(r.output_dir)
    root.mkdir(parents=True, exist_ok=True)
    demos = study.stage_demos(r, root)
    chains = study.stage_chains(r, root)
    data = stage_policy_data(r, root, demos, None, study.Encoders(r))
    ckpts = study.stage_policies(r, root, data, methods=["lcbc"])
    files: dict[str, dict] = {
        mode: {"lcbc": per_method["lcbc"]}  # LCBC's evaluation is the study's own
        for mode, per_method in study.stage_eval(r, root, chains, ckpts).items()
    }
    arms = {a: ARMS[a] for a in cfg.arms}
    results = arm_runs(r, root, data, chains, ["lisa"], arms, "ab_lisa_vq", lambda a, m: a, study_arm=False)
    for mode, per_arm in results.files.items():
        files[mode].update(per_arm)
    perplexity = {
        arm: [
            last_perplexity(root / "ab_lisa_vq" / arm / "policies" / "lisa" / f"seed{s}" / "train.log")
            for s in range(r.policy_seeds)
        ]
        for arm in cfg.arms
    }
    first = root / "ab_lisa_vq" / cfg.arms[0] / "policies" / "lisa" / "seed0" / "train" / "checkpoints"
    codes = json.loads((first / "last" / "pretrained_model" / "config.json").read_text(encoding="utf-8"))[
        "num_codes"
    ]
    labels = {"lcbc": METHOD_LABELS["lcbc"], **{a: f"LISA:{a}" for a in cfg.arms}}
    groups = {mode: summarise_methods(per_method, labels) for mode, per_method in files.items()}
    out = root / "ab_lisa_vq"
    notes = [
        f"preset `{r.preset}`: {r.policy_episodes} policy demos, {r.policy_steps} lerobot-train steps x "
        f"batch {r.policy_batch_size}, {r.eval_chains} chains of 5, env seed {r.eval_seed}; mean ± sample "
        f"std over {r.policy_seeds} policy seed(s). Every LISA arm: --policy.skill_source=vq.",
        *(
            f"`{a}`: {' '.join(ARMS[a].flags) or 'the policy defaults'}; code perplexity at the end of training "
            f"(of {codes} codes): " + ", ".join("n/a" if p is None else f"{p:.1f}" for p in perplexity[a])
            for a in cfg.arms
        ),
    ]
    text = "## VQ-LISA A/B (issue 19)\n\n" + "\n".join(
        markdown_table(groups[mode], study.MODE_TITLES[mode]) for mode in groups
    )
    text += "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.md").write_text(text, encoding="utf-8")
    write_csv(groups, out / "results.csv")
    bar_plot(groups, out / "results.png", title="VQ-LISA arms vs LCBC, Playtable, CALVIN protocol")
    (out / "perplexity.json").write_text(json.dumps(perplexity, indent=2) + "\n", encoding="utf-8")
    print(text)
    return {"md": out / "results.md", "csv": out / "results.csv", "png": out / "results.png"}


@command("ab_lisa_vq.py")
def main(cfg: ABConfig) -> None:
    print(f"results: {run_ab(cfg)['md']}")


if __name__ == "__main__":
    main()
