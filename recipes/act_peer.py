"""A stock LeRobot peer for the low level (issue 31): ACT trained per task on a finished study's demos.

    bash .ci/uv run python recipes/act_peer.py --preset standard
    bash .ci/uv run python recipes/act_peer.py --preset standard --act_steps=3000 --episodes_per_task=20

For each task of the study's task set, the policy demos' segments of that task become the episodes
of a state-only LeRobot dataset (robot state, scene state, action: what LISA's low level reads);
LeRobot's own ACT (``--policy.type=act``: action chunks, temporal ensembling, its VAE) is trained on
it with ``lerobot-train`` and rolled out on one-task episodes of that task from the start states
where it is possible, the same episodes ``recipes/diagnose_policies.py`` gives LISA's low level with
the oracle's skill. Writes ``<output_dir>/act_peer/results.md`` (ACT beside the low level, when the
diagnostics exist) and ``act_peer.json``. Stages resume.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dataclasses import dataclass, field  # noqa: E402

from kisa_lerobot.cli import command  # noqa: E402
from kisa_lerobot.study.config import StudyConfig  # noqa: E402
from kisa_lerobot.study.policy_training import PolicyRun  # noqa: E402


@dataclass
class ActPeerConfig(StudyConfig):
    act_steps: int = 3000
    act_chunk_size: int = 20
    act_dim_model: int = 256
    act_layers: int = 2
    act_lr: float = 1e-4
    episodes_per_task: int = 20
    act_tasks: list[str] = field(default_factory=list)
    """The tasks to train an ACT for (empty: every task of the study's task set)."""


@dataclass
class ActRun(PolicyRun):
    """One ACT run: LeRobot's policy with its own flags (no LCBC / LISA method table)."""

    act_flags: tuple[str, ...] = ()

    def command(self) -> list[str]:
        from kisa_lerobot.lerobot_compat import TRACKING_OFF
        from kisa_lerobot.study.policy_training import lerobot_train_executable

        return [
            lerobot_train_executable(),
            "--policy.type=act",
            *self.act_flags,
            f"--dataset.repo_id={self.repo_id}",
            f"--dataset.root={self.dataset_root}",
            f"--output_dir={self.output_dir}",
            f"--job_name=act_{self.method}",
            f"--seed={self.seed}",
            f"--steps={self.steps}",
            f"--save_freq={self.steps}",
            f"--log_freq={self.log_freq}",
            f"--batch_size={self.batch_size}",
            f"--policy.device={self.device}",
            "--num_workers=0",
            *TRACKING_OFF,
            "--policy.push_to_hub=false",
        ]


def task_dataset(source_root, episodes: list[dict], task: str, out) -> tuple[str, int]:
    """The segments of ``task`` in the demos as a state-only LeRobot dataset at ``out`` (built once,
    atomically); (repo_id, number of episodes)."""
    import shutil
    import tempfile
    from pathlib import Path

    import numpy as np
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kisa_lerobot.sim.playtable.state import ACTION_NAMES, ROBOT_OBS_NAMES, SCENE_OBS_NAMES
    from kisa_lerobot.sim.playtable.tasks import TASKS

    repo_id = f"local/act_peer_{task}"
    out = Path(out)
    if (out / "meta" / "info.json").is_file():
        return repo_id, int(LeRobotDataset(repo_id, root=out, video_backend="pyav").meta.total_episodes)
    keys = {
        "observation.state": ROBOT_OBS_NAMES,
        "observation.environment_state": SCENE_OBS_NAMES,
        "action": ACTION_NAMES,
    }
    table = pq.read_table(
        sorted(Path(source_root).rglob("data/*/*.parquet")), columns=["episode_index", "frame_index", *keys]
    )
    cols = {k: np.stack(table.column(k).to_pylist()).astype(np.float32) for k in keys}
    ep_of, frame_of = table.column("episode_index").to_numpy(), table.column("frame_index").to_numpy()
    features = {k: {"dtype": "float32", "shape": (len(n),), "names": list(n)} for k, n in keys.items()}
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    ds = LeRobotDataset.create(
        repo_id, 15, features, root=tmp / "ds", robot_type="playtable_hand", use_videos=False
    )
    n = 0
    for ep in episodes:
        ends = list(ep["keyframes"])
        starts = [0, *[k + 1 for k in ends[:-1]]]
        rows = np.flatnonzero(ep_of == int(ep["episode_index"]))
        rows = rows[np.argsort(frame_of[rows])]
        for name, lo, hi in zip(ep["tasks"], starts, ends, strict=True):
            if name != task:
                continue
            for i in rows[lo : hi + 1]:
                ds.add_frame({**{k: v[i] for k, v in cols.items()}, "task": TASKS[task].instructions[0]})
            ds.save_episode()
            n += 1
    ds.finalize()
    if n:  # a task no demo does gets no dataset (and no ACT)
        os.replace(tmp / "ds", out)
    shutil.rmtree(tmp, ignore_errors=True)
    return repo_id, n


def run(cfg: ActPeerConfig) -> dict:
    import json
    from pathlib import Path

    import numpy as np

    from kisa_lerobot.sim.playtable.evaluation import evaluate
    from kisa_lerobot.sim.playtable.tasks import task_set
    from kisa_lerobot.study.config import resolve
    from kisa_lerobot.study.diagnostics import one_task_episodes
    from kisa_lerobot.study.policy_training import train_runs_warm
    from kisa_lerobot.study.rollout import CheckpointSlotPolicies, make_rollout_env
    from kisa_lerobot.study.stages import Stage

    r = resolve(cfg)
    root = Path(r.output_dir)
    out = root / "act_peer"
    (out / "data").mkdir(parents=True, exist_ok=True)
    episodes = json.loads(
        (root / "demos" / "policy" / "data" / "train" / "meta" / "playtable_episodes.json").read_text()
    )
    flags = (
        f"--policy.chunk_size={cfg.act_chunk_size}",
        "--policy.n_action_steps=1",
        "--policy.temporal_ensemble_coeff=0.01",
        f"--policy.dim_model={cfg.act_dim_model}",
        f"--policy.dim_feedforward={4 * cfg.act_dim_model}",
        f"--policy.n_encoder_layers={cfg.act_layers}",
        f"--policy.n_vae_encoder_layers={cfg.act_layers}",
        f"--policy.optimizer_lr={cfg.act_lr}",
        "--policy.pretrained_backbone_weights=null",
    )
    runs, stages, tasks = [], {}, []
    for task in cfg.act_tasks or task_set(r.task_set):
        repo_id, n = task_dataset(
            root / "policy_data" / "ground_truth" / "data", episodes, task, out / "data" / task
        )
        if not n:
            print(f"[skip] act_peer/{task}: no demo does it")
            continue
        tasks.append(task)
        run_ = ActRun(
            task,
            r.seed,
            out / "data" / task,
            repo_id,
            out / task / "train",
            cfg.act_steps,
            r.policy_batch_size,
            device=r.device,
            log_freq=max(1, cfg.act_steps // 10),
            act_flags=flags,
        )
        stage = Stage(f"act_peer/{task}", out / task, {"command": run_.command()[1:], "episodes": n})
        if not stage.is_done():
            stage.record_start()
            runs.append(run_)
            stages[task] = stage
    if runs:
        train_runs_warm(
            runs,
            jobs=r.train_jobs,
            on_done=lambda run_, s: stages[run_.method].mark_done({"train_s": round(s, 1)}),
            progress=r.progress,
        )
    results = {}
    for i, task in enumerate(tasks):
        path = out / task / "result.json"
        if not path.is_file():
            vec = make_rollout_env(r.eval_envs, 1, "subtask")
            try:
                policy = CheckpointSlotPolicies(out / task / "train", vec.num_envs)
                chains = one_task_episodes(task, cfg.episodes_per_task, r.eval_seed + 7919 * i)
                res = evaluate(policy, vec, chains, seed=r.eval_seed + 100_000 * i, progress=r.progress)
            finally:
                vec.close()
            res.to_json(path)
        doc = json.loads(path.read_text())
        results[task] = doc["task_successes"][task] / max(1, doc["task_attempts"][task])
    diag = root / "diagnostics" / "diagnostics.json"
    oracle = {}
    if diag.is_file():
        runs_ = json.loads(diag.read_text())["oracle_skill"].get("lisa_gt", [])
        oracle = {t: [run_[t]["rate"] for run_ in runs_] for t in tasks}
    lines = [
        "## ACT per task vs LISA's low level with the oracle's skill (issue 31)",
        "",
        "| task | ACT (1 seed) | LISA low level, oracle skill (seeds) |",
        "|---|---|---|",
    ]
    for t in tasks:
        low = f"{100 * np.mean(oracle[t]):.0f} % ({len(oracle[t])})" if oracle.get(t) else "n/a"
        lines.append(f"| {t} | {100 * results[t]:.0f} % | {low} |")
    lines.append("")
    lines.append(
        f"- ACT: {' '.join(flags)}, {cfg.act_steps} steps x batch {r.policy_batch_size}, per task on its "
        f"segments of the {r.policy_episodes} policy demos; {cfg.episodes_per_task} one-task episodes each."
    )
    (out / "results.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "act_peer.json").write_text(
        json.dumps({"act": results, "oracle_low_level": oracle}, indent=2) + "\n"
    )
    print("\n".join(lines))
    return {"md": out / "results.md"}


@command("act_peer.py")
def main(cfg: ActPeerConfig) -> None:
    print(f"results: {run(cfg)['md']}")


if __name__ == "__main__":
    main()
