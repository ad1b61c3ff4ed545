"""Train the study's policies with LeRobot's own ``lerobot-train`` (one subprocess per run).

Why subprocesses: ``lerobot-train`` is the command users run, plugin discovery included (the
lcbc / lisa distributions are found by their names, no extra flag), and each run gets a clean
process (its own seed, logging, accelerate state). Runs are independent, so up to ``jobs`` of
them go at once (one torch thread each); every run's stdout/stderr is kept in ``train.log``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from kisa_lerobot.lerobot_compat import TRACKING_OFF
from kisa_lerobot.study.warm_train import THREADED_EXIT

# method -> (policy type, extra lerobot-train flags, which dataset variant it trains on)
METHODS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "lcbc": ("lcbc", (), "ground_truth"),
    "lisa": ("lisa", ("--policy.skill_source=vq",), "ground_truth"),
    "lisa_weak": ("lisa", ("--policy.skill_source=annotations",), "weak"),
    "lisa_kisa": ("lisa", ("--policy.skill_source=annotations",), "kisa"),
    "lisa_gt": ("lisa", ("--policy.skill_source=annotations",), "ground_truth"),
    "lisa_weak_lib": ("lisa", ("--policy.skill_source=annotations",), "weak_lib"),
    "lisa_kisa_lib": ("lisa", ("--policy.skill_source=annotations",), "kisa_lib"),
}
ANNOTATED_METHODS = tuple(
    m for m, (_, flags, _) in METHODS.items() if "--policy.skill_source=annotations" in flags
)
"""The LISA variants trained on a dataset's skill annotations (their high level imitates the labels)."""
METHOD_LABELS = {
    "lcbc": "LCBC",
    "lisa": "LISA",
    "lisa_weak": "LISA+weak (UVD+FT-)",
    "lisa_kisa": "LISA+KISA",
    "lisa_gt": "LISA+GT (oracle)",
    "lisa_weak_lib": "LISA+weak (UVD+FT-, library-wide)",
    "lisa_kisa_lib": "LISA+KISA (library-wide, refined)",
}


class PolicyTrainingError(RuntimeError):
    """``lerobot-train`` exited with an error; the message names its log."""


@dataclass
class PolicyRun:
    method: str
    seed: int
    dataset_root: Path
    repo_id: str
    output_dir: Path  # lerobot-train's --output_dir (must not exist when a run starts)
    steps: int
    batch_size: int
    device: str = "cpu"
    save_freq: int | None = None
    log_freq: int = 50
    num_workers: int = 0
    lr: float | None = None
    """Low-level / LCBC learning rate (None: the policy's default)."""
    skill_predictor_lr: float | None = None
    """LISA's skill-predictor learning rate (None: the policy's default)."""
    action_history: bool | None = None
    """Past actions as decision-transformer tokens (None: the policy's default)."""
    instruction_view: str | None = None
    """What LISA's skill predictor reads of the instruction, 'tokens' or 'clauses' (None: the policy's
    default); LCBC always reads the pooled sentence embedding."""
    window_loading: str | None = None
    """--policy.window_loading: 'memory' (history windows gathered from in-memory columns) or
    'delta_timestamps' (LeRobot's dataset assembles them); None: the policy's default (memory)."""
    dropout: float | None = None
    """Transformer dropout of the policy (None: the policy's default)."""
    lr_schedule: str | None = None
    """'constant' or 'cosine' (decay over --steps; None: the policy's default)."""
    d_model: int | None = None
    """Transformer width of LCBC and both LISA levels (None: the policy's default)."""
    subtask_instruction_prob: float | None = None
    """LISA's share of skill-predictor samples read in the subtask-mode view (None: the policy's default)."""
    skill_memory: bool | None = None
    """LISA on annotations: the skill predictor also reads its previous decision's skill (None: the
    policy's default); not passed to LCBC or skill discovery, which have no annotated skills."""
    completion_weight: float | None = None
    """LISA on annotations: --policy.completion_weight (None: the policy's default); not passed to LCBC or
    skill discovery, which have no keyframes."""
    ema: str | None = None
    """LeRobot's EMA of the policy weights, ``--ema.type`` (LeRobot >= 0.7; None: none). An EMA run is
    evaluated with the averaged weights (``pretrained_model_ema/``, what LeRobot pushes)."""
    extra_args: list[str] = field(default_factory=list)

    @property
    def uses_ema(self) -> bool:
        """Whether lerobot-train keeps an EMA: ``ema`` or an ``--ema.type`` among ``extra_args`` (an
        A/B arm's flags)."""
        return self.ema is not None or any(a.startswith("--ema.type=") for a in self.extra_args)

    @property
    def pretrained_dir(self) -> Path:
        last = self.output_dir / "checkpoints" / "last"
        return last / ("pretrained_model_ema" if self.uses_ema else "pretrained_model")

    @property
    def log_path(self) -> Path:
        return self.output_dir.parent / "train.log"

    def command(self) -> list[str]:
        if self.method not in METHODS:
            raise ValueError(f"Unknown method {self.method!r}; choose from {sorted(METHODS)}.")
        policy_type, flags, _ = METHODS[self.method]
        tuned = [f"--policy.optimizer_lr={self.lr}"] if self.lr is not None else []
        if policy_type == "lisa" and self.skill_predictor_lr is not None:
            tuned.append(f"--policy.skill_predictor_lr={self.skill_predictor_lr}")
        if policy_type == "lisa" and self.instruction_view is not None:
            tuned.append(f"--policy.instruction_view={self.instruction_view}")
        if self.action_history is not None:
            tuned.append(f"--policy.action_history={str(self.action_history).lower()}")
        if self.dropout is not None:
            tuned.append(f"--policy.dropout={self.dropout}")
        if self.lr_schedule is not None:
            tuned.append(f"--policy.lr_schedule={self.lr_schedule}")
        if self.window_loading is not None:
            tuned.append(f"--policy.window_loading={self.window_loading}")
        if self.d_model is not None:
            tuned.append(f"--policy.d_model={self.d_model}")
        if policy_type == "lisa" and self.subtask_instruction_prob is not None:
            tuned.append(f"--policy.subtask_instruction_prob={self.subtask_instruction_prob}")
        if self.method in ANNOTATED_METHODS and self.skill_memory is not None:
            tuned.append(f"--policy.skill_memory={str(self.skill_memory).lower()}")
        if self.method in ANNOTATED_METHODS and self.completion_weight:
            tuned.append(f"--policy.completion_weight={self.completion_weight}")
        if self.ema is not None:
            tuned.append(f"--ema.type={self.ema}")
        if self.num_workers > 0 and self.device == "cpu":
            # LeRobot's default "spawn" re-imports torch + LeRobot in every loader worker (tens of
            # seconds here); the CPU-only parent holds no CUDA state, so fork is safe and instant.
            tuned.append("--dataloader_multiprocessing_context=fork")
        return [
            lerobot_train_executable(),
            f"--policy.type={policy_type}",
            *flags,
            f"--dataset.repo_id={self.repo_id}",
            f"--dataset.root={self.dataset_root}",
            f"--output_dir={self.output_dir}",
            f"--job_name={self.method}_seed{self.seed}",
            f"--seed={self.seed}",
            f"--steps={self.steps}",
            f"--save_freq={self.save_freq or self.steps}",
            f"--log_freq={self.log_freq}",
            f"--batch_size={self.batch_size}",
            f"--policy.device={self.device}",
            f"--num_workers={self.num_workers}",
            *TRACKING_OFF,
            "--policy.push_to_hub=false",
            *tuned,
            *self.extra_args,
        ]


def lerobot_train_executable() -> str:
    exe = Path(sys.executable).parent / "lerobot-train"
    if exe.is_file():
        return str(exe)
    found = shutil.which("lerobot-train")
    if not found:
        raise FileNotFoundError(
            "lerobot-train is not on PATH nor beside this Python; install lerobot[training] (uv sync)."
        )
    return found


def _env(threads: int) -> dict[str, str]:
    return {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "WANDB_MODE": "disabled",
        "OMP_NUM_THREADS": str(threads),
        "MKL_NUM_THREADS": str(threads),
        "TOKENIZERS_PARALLELISM": "false",
    }


def _start(run: PolicyRun, threads: int) -> subprocess.Popen:
    _prepare(run)
    log = open(run.log_path, "a", encoding="utf-8")  # noqa: SIM115 (closed when the process ends)
    proc = subprocess.Popen(
        run.command(), stdout=log, stderr=subprocess.STDOUT, env=_env(threads), cwd=run.output_dir.parent
    )
    proc._kisa_log = log  # type: ignore[attr-defined]
    return proc


def _tail(path: Path, n: int = 40) -> str:
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return ""
    keep = [ln for ln in lines if "Traceback" in ln or "Error" in ln or not ln.startswith(" ")]
    return "\n".join(keep[-n:])


def _failure(run: PolicyRun, rc: int) -> str:
    return (
        f"lerobot-train for {run.method} seed {run.seed} failed (exit {rc}); log {run.log_path}:\n"
        + _tail(run.log_path)
    )


def _prepare(run: PolicyRun) -> None:
    """A fresh output dir (lerobot-train refuses an existing one) and the log headed by the command."""
    if run.output_dir.exists():  # an interrupted run
        shutil.rmtree(run.output_dir)
    run.output_dir.parent.mkdir(parents=True, exist_ok=True)
    run.log_path.write_text(" ".join(run.command()) + "\n", encoding="utf-8")


def train_runs_warm(
    runs: Sequence[PolicyRun],
    jobs: int = 1,
    threads_per_job: int = 1,
    on_done: Callable[[PolicyRun, float], None] | None = None,
    progress: bool = True,
) -> None:
    """``train_runs`` through one warm server (``kisa_lerobot.study.warm_train``): LeRobot and MiniLM
    are imported once and every run is a forked child calling ``lerobot_train.main()`` with the same
    argv as the ``lerobot-train`` command. CPU runs only (see that module)."""
    import json
    import signal

    runs = list(runs)
    for run in runs:
        _prepare(run)
    spec = {
        "jobs": jobs,
        "runs": [
            {
                "argv": run.command()[1:],
                "log": str(run.log_path),
                "cwd": str(run.output_dir.parent),
            }
            for run in runs
        ],
    }
    # pyarrow's bundled jemalloc starts a background thread when it loads, unless told not to: the
    # server forks its runs, which is only safe from a process with one thread
    env = {**_env(threads_per_job), "JE_ARROW_MALLOC_CONF": "background_thread:false"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "kisa_lerobot.study.warm_train"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        env=env,
        text=True,
        start_new_session=True,  # its forked children share its process group: one killpg ends all
        cwd=str(Path(__file__).resolve().parents[2]),
    )
    failures: list[str] = []
    reported = 0
    bar = tqdm(total=len(runs), desc="lerobot-train runs (warm)", unit="run", disable=not progress)
    try:
        proc.stdin.write(json.dumps(spec))
        proc.stdin.close()
        for line in proc.stdout:
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            run = runs[int(msg["index"])]
            reported += 1
            bar.update()
            if msg["rc"] != 0 or not run.pretrained_dir.is_dir():
                failures.append(_failure(run, msg["rc"]))
            elif on_done is not None:
                on_done(run, float(msg["seconds"]))
        rc = proc.wait()
        refused = rc == THREADED_EXIT and reported == 0  # it would not fork (its reason is on stderr)
        if rc != 0 and not failures and not refused:
            failures.append(f"The warm training server exited with {rc} before finishing every run.")
    finally:
        if proc.poll() is None:  # interrupted: do not leave orphans behind
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
        bar.close()
    if failures:
        raise PolicyTrainingError("\n\n".join(failures))
    if refused:
        print("[note] the warm training server cannot fork safely here: each run starts its own process")
        train_runs(runs, jobs, threads_per_job, on_done, progress)


def train_runs(
    runs: Sequence[PolicyRun],
    jobs: int = 1,
    threads_per_job: int = 1,
    on_done: Callable[[PolicyRun, float], None] | None = None,
    progress: bool = True,
) -> None:
    """Run every ``lerobot-train`` in ``runs`` (``jobs`` at a time); ``on_done(run, seconds)`` is
    called as each one finishes successfully. Raises ``PolicyTrainingError`` on the first failure
    (after the runs already going have finished)."""
    queue = list(runs)[::-1]
    active: list[tuple[PolicyRun, subprocess.Popen, float]] = []
    failures: list[str] = []
    bar = tqdm(total=len(queue), desc="lerobot-train runs", unit="run", disable=not progress)
    try:
        while queue or active:
            while queue and len(active) < max(1, jobs) and not failures:
                run = queue.pop()
                active.append((run, _start(run, threads_per_job), time.time()))
            time.sleep(0.5)
            still = []
            for run, proc, t0 in active:
                rc = proc.poll()
                if rc is None:
                    still.append((run, proc, t0))
                    continue
                proc._kisa_log.close()  # type: ignore[attr-defined]
                bar.update()
                if rc != 0 or not run.pretrained_dir.is_dir():
                    failures.append(_failure(run, rc))
                elif on_done is not None:
                    on_done(run, time.time() - t0)
            active = still
            if failures and not queue and not active:
                break
            if failures:
                queue.clear()
    finally:
        for _, proc, _ in active:  # interrupted: do not leave orphans behind
            proc.terminate()
            proc.wait()
        bar.close()
    if failures:
        raise PolicyTrainingError("\n\n".join(failures))
