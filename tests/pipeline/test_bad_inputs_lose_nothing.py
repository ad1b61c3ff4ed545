"""Bad inputs of issue 34, through ``kisa-annotate`` as a user runs it: one line naming the file or
episode and the fix (or the input handled), the source byte for byte as it was, no output left."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kisa_lerobot.commands.annotate import main
from kisa_lerobot.data import open_dataset, read_annotations
from kisa_lerobot.data.output_lock import lock_path
from kisa_lerobot.data.synthetic import make_synthetic_dataset

CAMERA = "observation.images.top"
REPO = Path(__file__).resolve().parents[2]


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _argv(trained, root: Path, out: Path, *extra: str) -> list[str]:
    return [f"--checkpoint={trained[0]}", f"--root={root}", f"--new_root={out}", "--device=cpu", *extra]


def _one_line_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 1
    stderr = capsys.readouterr().err.rstrip()
    last = stderr.splitlines()[-1]
    assert last.startswith("kisa-annotate: error: "), stderr[-2000:]  # on a line of its own
    return last


@pytest.fixture(scope="module")
def video_source(tmp_path_factory) -> Path:
    """Three episodes with the checkpoint's camera as AV1 video (the pipeline fixtures are PNG)."""
    root = tmp_path_factory.mktemp("video") / "source"
    make_synthetic_dataset(
        root, num_episodes=3, segment_lengths=None, use_videos=True, seed=5, image_size=(48, 48)
    )
    return root


@pytest.fixture
def copy_of(video_source, tmp_path):
    def make(name="source") -> Path:
        dst = tmp_path / name
        shutil.copytree(video_source, dst)
        return dst

    return make


def _video_file(root: Path) -> Path:
    (path,) = sorted((root / "videos" / CAMERA).rglob("*.mp4"))
    return path


@pytest.mark.parametrize("damage", ["truncated", "unreadable"])
def test_a_truncated_or_unreadable_video_is_named_with_its_episode(
    trained, copy_of, tmp_path, capsys, damage
):
    root = copy_of()
    video = _video_file(root)
    data = video.read_bytes()
    video.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x00not a video" * 64)
    before = _digest(root)
    err = _one_line_error(_argv(trained, root, tmp_path / "out"), capsys)
    assert str(video) in err and "episode" in err and "--episodes" in err, err
    assert "truncated" in err or "does not decode" in err, err
    assert _digest(root) == before
    assert not (tmp_path / "out").exists() and not lock_path(tmp_path / "out").exists()


def test_a_lance_dataset_is_refused_before_any_model_loads(trained, copy_of, tmp_path, capsys):
    root = copy_of()
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps({**info, "storage_format": "lance"}, indent=4))
    before = _digest(root)
    err = _one_line_error(_argv(trained, root, tmp_path / "out"), capsys)
    assert str(info_path) in err and "storage_format 'lance'" in err and "parquet" in err, err
    assert _digest(root) == before and not (tmp_path / "out").exists()


def test_a_camera_missing_from_some_episodes_is_named_and_the_others_annotate(
    trained, copy_of, tmp_path, capsys
):
    root = copy_of()
    (episodes_file,) = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    table = pq.read_table(episodes_file)
    column = f"videos/{CAMERA}/from_timestamp"
    values = table[column].to_pylist()
    values[1] = None  # episode 1 was recorded without this camera
    table = table.set_column(table.schema.get_field_index(column), column, pa.array(values, pa.float64()))
    pq.write_table(table, episodes_file)
    before = _digest(root)
    err = _one_line_error(_argv(trained, root, tmp_path / "out"), capsys)
    assert f"Episodes [1] of local/source have no {CAMERA!r} video" in err and "--episodes='[0,2]'" in err, (
        err
    )
    assert not (tmp_path / "out").exists()
    main(_argv(trained, root, tmp_path / "out", "--episodes=[0,2]"))  # the fix the message names
    labels = read_annotations(open_dataset(root=tmp_path / "out"))
    assert {s.skill for s in labels[1].segments} == {-1}  # copied as it was: not annotated
    assert all(s.skill >= 0 for e in (0, 2) for s in labels[e].segments)
    assert _digest(root) == before


def _non_ascii_dataset(root: Path) -> list[str]:
    """Two episodes whose tasks are not ASCII (LeRobot's own writer, PNG frames)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tasks = ["öffne die Schublade, dann schalte das Licht ein", "打开抽屉，然后关灯 🟢"]
    features = {
        CAMERA: {"dtype": "image", "shape": (48, 48, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["a", "b", "c", "d"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["dx", "dy"]},
    }
    ds = LeRobotDataset.create(
        "local/non_ascii", 10, features, root=root, use_videos=False, video_backend="pyav"
    )
    rng = np.random.default_rng(0)
    for task in tasks:
        for _ in range(12):
            ds.add_frame(
                {
                    CAMERA: rng.integers(0, 255, (48, 48, 3), dtype=np.uint8),
                    "observation.state": rng.normal(size=4).astype(np.float32),
                    "action": rng.normal(size=2).astype(np.float32),
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    return tasks


def test_non_ascii_task_strings_are_kept_exactly(trained, tmp_path, capsys):
    root = tmp_path / "source"
    tasks = _non_ascii_dataset(root)
    before = _digest(root)
    main(_argv(trained, root, tmp_path / "out"))
    out = open_dataset(root=tmp_path / "out")
    assert [list(out.meta.episodes[e]["tasks"]) for e in range(2)] == [[t] for t in tasks]
    assert set(read_annotations(out)) == {0, 1}
    assert _digest(root) == before
    # aligning to a task that names no skill of the library is a one-line error naming the episode
    err = _one_line_error(_argv(trained, root, tmp_path / "aligned", "--align_to_task=true"), capsys)
    assert "Episode 0" in err and not (tmp_path / "aligned").exists()


def test_two_runs_for_one_new_root_one_wins_the_other_refuses(trained, labelled, tmp_path, capsys):
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(
        [sys.executable, "-m", "kisa_lerobot.commands.annotate", *_argv(trained, labelled[0].root, out)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lock = lock_path(out)
    deadline = time.monotonic() + 300
    while not lock.exists():  # the first run holds the lock from its first check on
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.05)
    err = _one_line_error(_argv(trained, labelled[0].root, out), capsys)
    assert "Another run is writing" in err and str(lock) in err, err
    stdout, stderr = first.communicate(timeout=600)
    assert first.returncode == 0, stderr[-3000:]
    assert set(read_annotations(open_dataset(root=out))) == set(range(labelled[0].meta.total_episodes))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder, no lock left
