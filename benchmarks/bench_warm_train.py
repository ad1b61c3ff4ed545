"""What the warm training server saves: the same lerobot-train runs through it and as plain processes.

    python benchmarks/bench_warm_train.py --study_dir=outputs/lisa_kisa_study/quick [--jobs=2] [--repeats=1]

Replays the ``lerobot-train`` argv of every finished ``policies/<method>/seed<k>`` stage of a study
folder (its ``stage_config.json``), with the output moved to a scratch folder, first through
``train_runs_warm`` (one server imports LeRobot and MiniLM, then forks a child per run), then
through ``train_runs`` (one fresh ``lerobot-train`` process per run), ``--jobs`` at a time as the
study runs them; prints the wall time of each pass and their difference per run. The study's runs
are short on a CPU, so the start-up each fresh process pays is a visible share of the stage.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from kisa_lerobot.study.policy_training import PolicyRun, lerobot_train_executable


@dataclass
class ReplayedRun:
    """The parts of ``PolicyRun`` the launchers read, for a recorded argv."""

    method: str
    seed: int
    argv: list[str]
    output_dir: Path

    pretrained_dir = PolicyRun.pretrained_dir  # where the study's own runs put them
    log_path = PolicyRun.log_path

    def command(self) -> list[str]:
        return [lerobot_train_executable(), *self.argv]


def recorded_runs(study_dir: Path, scratch: Path) -> list[ReplayedRun]:
    runs = []
    for cfg in sorted(study_dir.glob("policies/*/seed*/stage_config.json")):
        argv = json.loads(cfg.read_text(encoding="utf-8"))["config"]["command"]
        method, seed = cfg.parent.parent.name, int(cfg.parent.name.removeprefix("seed"))
        out = scratch / method / f"seed{seed}" / "train"
        argv = [a for a in argv if not a.startswith("--output_dir=")] + [f"--output_dir={out}"]
        runs.append(ReplayedRun(method, seed, argv, out))
    if not runs:
        raise SystemExit(f"{study_dir} has no finished policies/*/seed*/ stages; run the study first.")
    return runs


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--study_dir", type=Path, required=True)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--repeats", type=int, default=1)
    args = p.parse_args()
    from kisa_lerobot.study.policy_training import train_runs, train_runs_warm

    times: dict[str, list[float]] = {"warm": [], "fresh": []}
    with tempfile.TemporaryDirectory(prefix="bench_warm_") as tmp:
        for rep in range(args.repeats):
            for name, launch in (("warm", train_runs_warm), ("fresh", train_runs)):
                scratch = Path(tmp) / f"{name}{rep}"
                runs = recorded_runs(args.study_dir, scratch)
                t0 = time.perf_counter()
                launch(runs, jobs=args.jobs, threads_per_job=1, progress=False)
                times[name].append(time.perf_counter() - t0)
                shutil.rmtree(scratch)
                print(f"{name}: {len(runs)} runs, {args.jobs} at a time: {times[name][-1]:.1f} s", flush=True)
    n = len(runs)
    warm, fresh = min(times["warm"]), min(times["fresh"])
    print(
        f"best of {args.repeats}: warm {warm:.1f} s, fresh processes {fresh:.1f} s; the server saves "
        f"{fresh - warm:.1f} s ({(fresh - warm) / n:.1f} s a run, {100 * (fresh - warm) / fresh:.0f} % of the stage)"
    )


if __name__ == "__main__":
    sys.exit(main())
