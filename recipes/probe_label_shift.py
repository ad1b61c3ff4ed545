"""Probe (issue 31): does LISA+KISA (library-wide) lose to LISA+GT because KISA's boundaries come early?

    bash .ci/uv run python recipes/probe_label_shift.py --preset standard --shifts='[2]'

KISA's keyframes land a frame or a few before the oracle's, so the last frames of a segment (for the
button, the press itself) carry the next skill's label. This recipe moves every boundary of KISA's
library-wide labels ``shift`` frames later (the episode's last frame stays the last keyframe), writes
each shifted copy of the ``kisa_lib`` policy data beside the study's, prints its label quality against
the oracle's, and trains and evaluates LISA+KISA on it with the study's settings and seeds. Shift 0 is
the study's own runs. The study's stages are reused from the same ``output_dir`` (a finished
``train_lisa_kisa.py`` run with the same flags; run alone, the probe runs them itself). Writes
``<output_dir>/probe_label_shift/results.{md,csv,png}``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: headless rendering
os.environ.setdefault("HF_HUB_OFFLINE", "1")  # everything is local; never wait on the hub

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import ConfigError, command  # noqa: E402
from kisa_lerobot.pipeline.boundary_offset import shift_boundaries  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402


@dataclass
class ShiftConfig(StudyConfig):
    shifts: list[int] = field(default_factory=lambda: [0, 2])
    """Frames every boundary of KISA's labels moves later (0: the study's own runs)."""


def run_probe(cfg: ShiftConfig) -> dict:
    from pathlib import Path

    from kisa_lerobot.data import open_dataset, read_annotations
    from kisa_lerobot.data.ground_truth import read_skill_library
    from kisa_lerobot.study import pipeline as study
    from kisa_lerobot.study.ab import Arm, ArmResults, arm_runs, write_arm_results
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.policy_data import annotation_quality, stage_policy_data, write_variant
    from kisa_lerobot.study.stages import Stage, run_stage

    if not cfg.shifts or any(s < 0 for s in cfg.shifts):
        raise ConfigError(f"--shifts must be a non-empty list of frame counts >= 0, got {cfg.shifts}.")
    r = resolve(cfg)  # the study's own settings: its KISA stage is reused as it is
    if "lisa_kisa_lib" not in r.methods:
        raise ConfigError(
            f"--methods {r.methods} has no lisa_kisa_lib, whose labels this probe shifts: add it "
            "(the standard and full presets have it)."
        )
    root = Path(r.output_dir)
    enc = study.Encoders(r)
    demos = study.stage_demos(r, root)
    chains = study.stage_chains(r, root)
    kisa = study.stage_kisa(r, root, demos, enc)
    data = stage_policy_data(r, root, demos, kisa, enc)
    source = open_dataset(None, root=data["kisa_lib"]["root"])
    labels = read_annotations(source)
    library = read_skill_library(source.root)
    truth = read_annotations(open_dataset(None, root=data["ground_truth"]["root"]))
    merged = ArmResults({}, {}, {})
    notes = [
        f"preset `{r.preset}`: LISA+KISA (library-wide) on KISA's labels with every boundary moved later, "
        f"{r.policy_steps} steps x batch {r.policy_batch_size}, {r.eval_chains} chains of 5, env seed "
        f"{r.eval_seed}; mean ± sample std over {r.policy_seeds} policy seed(s)."
    ]

    def shifted_variant(shift: int, pred: dict) -> dict:
        d = root / "probe_label_shift" / f"shift{shift}"
        repo_id = f"local/playtable_policy_kisa_lib_shift{shift}"
        conf = {"source": str(source.root), "boundary_shift": shift}
        gt_root = data["ground_truth"]["root"]
        return run_stage(
            Stage(f"probe_label_shift/shift{shift}/data", d, conf),
            lambda: {
                "root": str(
                    write_variant(
                        gt_root, pred, library, d / "data", repo_id, "kisa", {"boundary_shift": shift}
                    )
                ),
                "repo_id": repo_id,
            },
        )

    for shift in cfg.shifts:
        name = f"shift{shift}"
        variant, pred = data["kisa_lib"], labels
        if shift:
            pred = {e: shift_boundaries(a, shift) for e, a in labels.items()}
            variant = shifted_variant(shift, pred)
        quality = annotation_quality(pred, truth)
        notes.append(
            f"`{name}` labels against the oracle's: " + ", ".join(f"{k} {v:.3f}" for k, v in quality.items())
        )
        print(notes[-1])
        res = arm_runs(
            r,
            root,
            {**data, "kisa_lib": variant},
            chains,
            ["lisa_kisa_lib"],
            {name: Arm()},
            "probe_label_shift",
            label=lambda arm, method: arm,
            study_arm=shift == 0,
        )
        for mode, rows in res.files.items():
            merged.files.setdefault(mode, {}).update(rows)
        merged.train_s.update(res.train_s)
        merged.steps.update(res.steps)
    return write_arm_results(
        merged,
        root / "probe_label_shift",
        "KISA's boundaries moved later (issue 31)",
        notes,
        study.MODE_TITLES,
    )


@command("probe_label_shift.py")
def main(cfg: ShiftConfig) -> None:
    print(f"results: {run_probe(cfg)['md']}")


if __name__ == "__main__":
    main()
