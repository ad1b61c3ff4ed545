"""One writer per output folder at a time.

Every writer here stages its output beside the target and renames it into place, so a reader never
sees half a dataset; but two runs started at once for the same target would both pass the "does it
exist" check, share the sharded job's work folder, and the second rename would fail late or (with
``--overwrite``) swap one run's result for the other's. A run therefore holds an exclusive lock on
``.<name>.kisa-lock`` beside the target from its first check to its last rename; a second run
refuses at once. The lock is the kernel's (``flock``), so a killed run releases it.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from kisa_lerobot.cli import UserError


class OutputBusyError(UserError, RuntimeError):
    """Another run is writing the same output folder."""


def lock_path(output_dir: str | Path) -> Path:
    output_dir = Path(output_dir).expanduser().absolute()
    return output_dir.parent / f".{output_dir.name}.kisa-lock"


@contextmanager
def exclusive_output(output_dir: str | Path, flag: str = "--new_root") -> Iterator[Path]:
    """Hold the lock of ``output_dir`` for the block; ``OutputBusyError`` if another run holds it."""
    path = lock_path(output_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(3):  # the file a finishing run removes may be the one we opened: open it anew
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputBusyError(
                f"Another run is writing {Path(output_dir)} (it holds {path}); wait for it to finish, or "
                f"choose another {flag}."
            ) from None
        try:
            if os.stat(path).st_ino == os.fstat(fd).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    else:
        raise OutputBusyError(f"Could not lock {path}: other runs keep replacing it; retry in a moment.")
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
        yield path
    finally:
        path.unlink(missing_ok=True)  # while still holding it, so no run locks a removed file
        os.close(fd)
