"""Each command's bad inputs as a user meets them: one ``<prog>: error: ...`` line on stderr naming
the problem and the fix, a non-zero exit status, no traceback. The commands' ``main`` (what the
console scripts call) runs in-process on the session's real dataset and checkpoint; the cheap ones
are also run as real processes in tests/test_cli.py."""

from __future__ import annotations

import json

import pytest

from kisa_lerobot.cli import DEBUG_ENV
from kisa_lerobot.commands import annotate, evaluate, train


@pytest.fixture(autouse=True)
def _no_debug(monkeypatch):
    monkeypatch.delenv(DEBUG_ENV, raising=False)


def _error(main, argv, capsys) -> str:
    """Run ``main(argv)``; the one error line it printed (stderr may hold progress bars before it)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code not in (0, None), err
    assert "Traceback" not in err, err
    errors = [line for line in err.splitlines() if ": error: " in line]
    assert len(errors) == 1 and err.strip().endswith(errors[0]), err
    return errors[0]


def test_kisa_train_errors(labelled, tmp_path, capsys):
    root = str(labelled[3])
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x").write_text("mine")
    line = _error(train.main, [f"--dataset_root={root}", f"--output_dir={busy}"], capsys)
    assert line.startswith("kisa-train: error: ") and "already exists; pass resume=true" in line
    argv = [
        f"--dataset_root={root}",
        f"--output_dir={tmp_path / 'ckpt'}",
        "--camera_key=observation.images.wrist",
    ]
    line = _error(train.main, argv, capsys)
    assert "Camera 'observation.images.wrist' is not in" in line and "observation.images.top" in line
    line = _error(train.main, [f"--dataset_root={tmp_path}", f"--output_dir={tmp_path / 'ckpt'}"], capsys)
    assert "is not a LeRobot dataset (no meta/info.json)" in line
    assert "--loop.steps: Couldn't parse" in _error(train.main, ["--loop.steps=many"], capsys)
    assert not (tmp_path / "ckpt").exists()


def test_kisa_annotate_errors(trained, labelled, tmp_path, capsys):
    ckpt, src = str(trained[0]), str(labelled[0].root)
    base = [f"--root={src}", f"--new_root={tmp_path / 'out'}", "--device=cpu"]
    line = _error(annotate.main, [f"--checkpoint={tmp_path}", *base], capsys)
    assert line.startswith("kisa-annotate: error: ") and "is not a kisa checkpoint" in line
    line = _error(
        annotate.main, [f"--checkpoint={ckpt}", *base, "--camera_key=observation.images.wrist"], capsys
    )
    assert "Camera 'observation.images.wrist' is not in" in line
    argv = [f"--checkpoint={ckpt}", *base, "--align_to_task=true", "--task_separator= and then "]
    line = _error(annotate.main, argv, capsys)
    assert "Episode 0 of" in line and "which are not skills of the library" in line
    other = tmp_path / "library.json"
    other.write_text(json.dumps({"version": 1, "skills": [{"name": "open_drawer"}]}))
    line = _error(annotate.main, [f"--checkpoint={ckpt}", *base, f"--skill_library={other}"], capsys)
    assert "skills not in the checkpoint: ['open_drawer']" in line
    assert _error(annotate.main, [*base, "--push_to_hub=true"], capsys).endswith(
        "--push_to_hub=true needs the hub id of the annotated copy: pass --new_repo_id=<user>/<name>. "
        "[traceback: --debug or "
        "KISA_DEBUG=1]"
    )
    assert not (tmp_path / "out").exists()


def test_kisa_eval_errors(labelled, tmp_path, capsys):
    root = str(labelled[3])
    base = [f"--train.dataset_root={root}", "--train.camera_key=observation.images.top"]
    base.append(f"--output_dir={tmp_path / 'eval'}")
    line = _error(evaluate.main, [*base, f"--test_root={root}", "--seeds=[]"], capsys)
    assert line.startswith("kisa-eval: error: ") and "seeds is empty" in line
    line = _error(evaluate.main, [*base, f"--test_root={root}", "--ablations=[no_such]"], capsys)
    assert "Unknown ablation 'no_such'" in line
    line = _error(evaluate.main, [*base, f"--test_root={tmp_path / 'missing'}"], capsys)
    assert "missing is not a LeRobot dataset" in line
