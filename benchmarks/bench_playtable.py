"""Playtable speed and expert figures: env steps/s physics-only and with the 128x128 static camera on
one pinned core, and the per-category scripted-expert success table, per variation level and
embodiment if asked.

    .venv/bin/python benchmarks/bench_playtable.py --trials 50
    .venv/bin/python benchmarks/bench_playtable.py --no_speed --chains 0 --trials 50 \\
        --levels none,shapes,placement,all --embodiments hand,arm

Pinning (os.sched_setaffinity) and LP_NUM_THREADS=1 keep Mesa's render threads from contending with
the physics (ARCHITECTURE.md 13); both are set before mujoco is imported.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["LP_NUM_THREADS"] = "1"

import numpy as np  # noqa: E402


def steps_per_second(render: bool, steps: int, seed: int = 0) -> tuple[float, float]:
    """(steps per wall-clock second, steps per CPU second of this process). On a shared machine the
    wall figure counts other processes' load; the CPU figure is what one core of our own gives."""
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=128, render=render, gripper_camera=False)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    # Random exploration with the hand kept over the desk: mostly small moves, the gripper toggling.
    actions = np.clip(rng.normal(0, 0.5, (steps, 7)), -1, 1)
    for a in actions[:20]:
        env.step(a)
    wall = cpu = 0.0
    for chunk in np.array_split(actions, max(1, steps // 150)):
        env.reset(seed=seed + len(chunk))  # resets are not env steps: timed outside
        t, c = time.perf_counter(), time.process_time()
        for a in chunk:
            env.step(a)
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
    env.close()
    return steps / wall, steps / cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=50, help="seeded expert trials per category (0 = skip)")
    ap.add_argument("--steps", type=int, default=1500, help="env steps per speed measurement")
    ap.add_argument("--core", type=int, default=0, help="CPU core to pin to")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--levels",
        default="none",
        help="comma-separated variation levels for the expert table (variation.LEVELS, e.g. "
        "'none,shapes,placement,all'); each gets its own table",
    )
    ap.add_argument(
        "--embodiments", default="hand", help="comma-separated embodiments for the expert table (hand,arm)"
    )
    ap.add_argument("--no_speed", action="store_true", help="skip the env steps/s measurement")
    ap.add_argument(
        "--chains", type=int, default=50, help="expert chains of 5 (CALVIN protocol) to run (0 = skip)"
    )
    ap.add_argument(
        "--task_set",
        default="all",
        help="the tasks the chains draw from (tasks.TASK_SETS, e.g. 'articulated', the standard preset's)",
    )
    args = ap.parse_args()
    os.sched_setaffinity(0, {args.core})

    load0 = os.getloadavg()[0]
    if not args.no_speed:
        phys = steps_per_second(False, args.steps, args.seed)
        cam = steps_per_second(True, args.steps, args.seed)
        print(
            f"load average before / after: {load0:.2f} / {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
        )
        print("env steps/s on one pinned core (15 Hz control, 30 substeps)   wall-clock   per CPU-second")
        print(f"  physics only                          (target >= 1000) {phys[0]:10.0f} {phys[1]:14.0f}")
        print(f"  with the 128x128 static camera        (target >=  500) {cam[0]:10.0f} {cam[1]:14.0f}")

    if args.trials > 0:
        from kisa_lerobot.sim.playtable.experts import benchmark_experts

        summary = []
        for embodiment in args.embodiments.split(","):
            for level in args.levels.split(","):
                c0 = time.process_time()
                table = benchmark_experts(
                    trials=args.trials, seed=args.seed, variation=level, embodiment=embodiment
                )
                cpu = time.process_time() - c0
                print(
                    f"\nscripted expert success per CALVIN category ({args.trials} seeded trials each; "
                    f"variation level {level!r}, embodiment {embodiment!r}; {cpu:.0f} CPU s):"
                )
                print(f"{'category':<20} {'success':>8} {'rate':>7} {'mean steps':>11} {'max steps':>10}")
                for cat, r in table.items():
                    rate = 100 * r["success"] / r["trials"]
                    print(
                        f"{cat:<20} {r['success']:>4}/{r['trials']:<3} {rate:6.1f}% {r['mean_steps']:11.1f} "
                        f"{r['max_steps']:10d}"
                    )
                ok = sum(r["success"] for r in table.values())
                n = sum(r["trials"] for r in table.values())
                worst = min(table.items(), key=lambda kv: kv[1]["success"] / kv[1]["trials"])
                summary.append((embodiment, level, ok, n, worst))
        print("(steps at 15 Hz; CALVIN's per-subtask budget of 360 steps at 30 Hz is 180 here)")
        if len(summary) > 1:
            print(f"\n{'embodiment':<11} {'level':<20} {'all categories':>15} {'worst category':>28}")
            for emb, level, ok, n, (wc, wr) in summary:
                print(
                    f"{emb:<11} {level:<20} {ok:>6}/{n:<4} {100 * ok / n:5.1f}% "
                    f"{wc:>18} {100 * wr['success'] / wr['trials']:5.1f}%"
                )

    if args.chains > 0:
        print(
            f"\nscripted experts through {args.chains} sampled chains of 5 of task set {args.task_set!r} (each"
        )
        print("expert starts where the previous one was when the oracle reported its task):")
        lengths = expert_chains(args.chains, args.seed, args.task_set)
        rates = " / ".join(f"{100 * np.mean(lengths >= k):.0f}%" for k in range(1, 6))
        print(f"  success at 1..5: {rates}   average length {lengths.mean():.2f}")


def expert_chains(n: int, seed: int, tasks: str = "all") -> np.ndarray:
    """Completed length of each of `n` seeded chains of 5 run by the experts (CALVIN's protocol: a
    chain stops at its first failure, 180 steps per subtask), drawn from task set `tasks`. A task set
    with few categories (the articulated one) repeats joints within a chain, so a drawer or door task
    can start part-way, where its opposite's oracle stopped it."""
    from tqdm import tqdm

    from kisa_lerobot.sim.playtable.chains import sample_chains
    from kisa_lerobot.sim.playtable.env import PlaytableEnv
    from kisa_lerobot.sim.playtable.experts import run_expert
    from kisa_lerobot.sim.playtable.tasks import task_set

    env = PlaytableEnv(render=False)
    rng = np.random.default_rng(seed)
    out = []
    for i, (state, chain) in enumerate(
        tqdm(sample_chains(n, seed=seed, tasks=task_set(tasks)), desc="chains", leave=False)
    ):
        env.reset(seed=seed + i, options={"initial_state": state, "tasks": chain})
        done = 0
        for task in chain:
            if not run_expert(env, task, rng, max_steps=180)[0]:
                break
            done += 1
        out.append(done)
    env.close()
    return np.array(out)


if __name__ == "__main__":
    main()
