"""Run many ``lerobot-train`` invocations from one warm process: import once, fork per run.

Why: on a small CPU machine each fresh ``lerobot-train`` process spends tens of seconds importing torch,
LeRobot, transformers and loading the frozen MiniLM before its first step; the quick study preset
trains 15 policies, so start-up alone would eat minutes of its budget. Here one server process
pays that once (no torch computation runs in it, and nothing it imports starts a thread, so
forking is safe: ``serve`` refuses to fork otherwise, and ``train_runs_warm`` then trains each
run in a process of its own), then forks a child per run
that calls LeRobot's own ``lerobot_train.main()`` with the run's argv, exactly what the
``lerobot-train`` console script does (plugin discovery included). Each child is still a separate
process with its own seed, logging and accelerate state, and writes its own ``train.log``.

Protocol: the parent sends one JSON document on stdin, ``{"jobs": N, "runs": [{"argv": [...],
"log": path, "cwd": path}, ...]}``; the server prints one JSON line per finished run,
``{"index": i, "rc": exit_code, "seconds": s}``, and stops starting new runs after the first
failure (``{"stop": true}`` on stdin is not needed: closing stdin is enough).

CPU only: a parent that never touched CUDA can fork safely, but we keep GPU runs on plain
subprocesses (their start-up is negligible next to hours of training).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

THREADED_EXIT = 3  # the server refused to fork (train_runs_warm then trains the runs one process each)


def _preload() -> None:
    """Import what every run needs without starting a thread: a forked child gets only the thread
    that forked it, so a lock another thread held at the fork would stay locked in the child."""
    import tqdm

    tqdm.tqdm.monitor_interval = 0  # no monitor thread for the bars of MiniLM's loading
    import torch

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    import lerobot.scripts.lerobot_train  # noqa: F401
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    from kisa_lerobot.policy_common.text import _load_minilm

    _load_minilm()  # weights only: the children share them copy-on-write


def _child(run: dict) -> None:
    """In the forked child: redirect output to the run's log and run LeRobot's training entry point."""
    fd = os.open(run["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    os.chdir(run["cwd"])
    sys.argv = ["lerobot-train", *run["argv"]]
    code = 0
    try:
        from lerobot.scripts.lerobot_train import main

        main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


def _threads() -> int:
    """This process's OS threads (Linux), the count Python's fork warning reads."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            return int(f.read().rsplit(")", 1)[1].split()[17])
    except OSError:
        return 1


def _thread_names() -> list[str]:
    return [p.read_text().strip() for p in sorted(Path("/proc/self/task").glob("*/comm"))]


def _settle(seconds: float = 10.0) -> int:
    """Wait for threads an import started and is finishing (joined pools exit a moment later)."""
    deadline = time.monotonic() + seconds
    while _threads() > 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    return _threads()


def serve() -> None:
    spec = json.loads(sys.stdin.read())
    _preload()
    threads = _settle()
    if threads > 1:
        print(
            f"the warm training server has {threads} threads after its imports ({_thread_names()}), "
            "so forking runs from it is unsafe",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(THREADED_EXIT)
    jobs = max(1, int(spec.get("jobs", 1)))
    queue = list(enumerate(spec["runs"]))[::-1]
    active: dict[int, tuple[int, float]] = {}  # pid -> (index, start time)
    failed = False
    while queue or active:
        while queue and len(active) < jobs and not failed:
            index, run = queue.pop()
            pid = os.fork()
            if pid == 0:
                _child(run)
            active[pid] = (index, time.time())
        if not active:
            break
        pid, status = os.wait()
        if pid not in active:
            continue
        index, t0 = active.pop(pid)
        rc = os.waitstatus_to_exitcode(status)
        failed = failed or rc != 0
        print(json.dumps({"index": index, "rc": rc, "seconds": round(time.time() - t0, 2)}), flush=True)


if __name__ == "__main__":
    serve()
