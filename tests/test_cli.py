"""One-line errors: the shared command wrapper in-process, and the cheap console scripts as real
subprocesses (the heavy ones, kisa-train and kisa-eval, are driven in-process in
tests/pipeline/test_cli_errors.py)."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from kisa_lerobot.cli import (
    DEBUG_ENV,
    ConfigError,
    OutputExistsError,
    UserError,
    command,
)

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@dataclass
class ToyConfig:
    count: int = 1
    case: str = "ok"

    def __post_init__(self):
        if self.count < 0:
            raise ConfigError(f"--count={self.count} is negative; pass a count >= 0.")
        if self.count > 100:
            raise ValueError("--count above 100 is too many")


@command("toy")
def toy(cfg: ToyConfig) -> str:
    if cfg.case == "exists":
        raise OutputExistsError("out/ already exists; choose another --output_dir.")
    if cfg.case == "multiline":
        raise UserError("first line\n  second line")
    if cfg.case == "missing_file":
        open("/nonexistent/kisa/file.json")  # noqa: SIM115
    if cfg.case == "bug":
        raise ZeroDivisionError("a bug keeps its traceback")
    if cfg.case == "interrupt":
        raise KeyboardInterrupt
    return "done"  # main() returns None: console scripts exit with its value


def _fails(argv, capsys, code=1) -> str:
    with pytest.raises(SystemExit) as exc:
        toy(argv)
    err = capsys.readouterr().err
    assert exc.value.code == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("toy: error: ") or err.startswith("toy: interrupted")
    return err.strip()


def test_wrapper_prints_one_line_per_user_error(capsys, monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    assert toy(["--count=3"]) is None
    assert "unrecognized arguments: --cuont=3" in _fails(["--cuont=3"], capsys, code=2)
    assert "--count: Couldn't parse 'x' into an int" in _fails(["--count=x"], capsys, code=2)
    assert "--count=-1 is negative; pass a count >= 0." in _fails(["--count=-1"], capsys)
    assert "--count above 100 is too many" in _fails(["--count=101"], capsys, code=2)
    assert "out/ already exists" in _fails(["--case=exists"], capsys)
    assert "error: first line second line [traceback:" in _fails(["--case=multiline"], capsys)
    assert "No such file or directory: /nonexistent/kisa/file.json" in _fails(["--case=missing_file"], capsys)
    assert _fails(["--case=interrupt"], capsys, code=130) == "toy: interrupted"
    with pytest.raises(ZeroDivisionError):  # not the user's fault: the traceback stays
        toy(["--case=bug"])


def test_debug_flag_and_environment_show_the_traceback(capsys, monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    with pytest.raises(OutputExistsError):
        toy(["--debug", "--case=exists"])
    with pytest.raises(OutputExistsError):
        toy(["--case=exists", "--debug=true"])
    _fails(["--case=exists", "--debug=false"], capsys)
    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(OutputExistsError):
        toy(["--case=exists"])
    monkeypatch.setenv(DEBUG_ENV, "0")
    _fails(["--case=exists"], capsys)


def test_the_library_errors_are_user_errors():
    from kisa_lerobot.data import (
        AnnotationError,
        AnnotationMismatchError,
        CameraKeyError,
        DatasetNotFoundError,
        NoAnnotationsError,
        SkillLibraryError,
    )
    from kisa_lerobot.encoders.base import NonFiniteEmbeddingError
    from kisa_lerobot.encoders.sampling import EmptyEpisodeError
    from kisa_lerobot.encoders.weights import WeightsMismatchError
    from kisa_lerobot.model.chain_alignment import TaskNotInLibraryError
    from kisa_lerobot.pipeline.annotator import EpisodeTooShortError
    from kisa_lerobot.pipeline.checkpoint import CheckpointMismatchError, SkillLibraryMismatchError

    errors = [AnnotationError, AnnotationMismatchError, CameraKeyError, DatasetNotFoundError]
    errors += [NoAnnotationsError, SkillLibraryError, NonFiniteEmbeddingError, EmptyEpisodeError]
    errors += [WeightsMismatchError, TaskNotInLibraryError, EpisodeTooShortError]
    errors += [CheckpointMismatchError, SkillLibraryMismatchError]
    assert [e.__name__ for e in errors if not issubclass(e, UserError)] == []
    assert str(CameraKeyError("no such camera")) == "no such camera"  # not KeyError's quoted repr


def _run(args, env=None, cwd=ROOT):
    import os

    full_env = {k: v for k, v in os.environ.items() if k != DEBUG_ENV}
    full_env.update(env or {})
    return subprocess.run(args, capture_output=True, text=True, env=full_env, cwd=cwd, timeout=300)


def test_console_scripts_print_one_line_without_traceback(tmp_path):
    """Real processes for the commands whose bad inputs fail before torch is imported."""
    existing = tmp_path / "annotated"
    existing.mkdir()
    cases = [
        ([BIN / "kisa-annotate", "--root=src", f"--new_root={existing}"], "already exists"),
        (
            [BIN / "kisa-annotate", "--new_root=" + str(tmp_path / "new"), f"--root={tmp_path}"],
            "is not a LeRobot dataset (no meta/info.json)",
        ),
        (
            [BIN / "kisa-playtable-demos", f"--output_dir={tmp_path / 'demos'}", "--task_set=everything"],
            "Unknown Playtable task set 'everything'",
        ),
        ([sys.executable, "recipes/train_lisa_kisa.py", "--preset=huge"], "--preset must be one of"),
    ]
    for args, message in cases:
        proc = _run(args)
        prog = Path(args[0]).name if args[0] != sys.executable else "train_lisa_kisa.py"
        assert proc.returncode == 1, proc.stderr
        assert "Traceback" not in proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: ") and message in lines[0], lines
    assert not (tmp_path / "new").exists() and not (tmp_path / "demos").exists()

    debug = _run([BIN / "kisa-annotate", "--root=src", f"--new_root={existing}"], env={DEBUG_ENV: "1"})
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "OutputExistsError" in debug.stderr
