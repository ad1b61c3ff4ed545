"""kisa-convert-calvin on a tiny split in CALVIN's exact layout and dtypes (see calvin_fixture)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from calvin_fixture import (
    EXPECTED_EPISODES,
    PLAN_FLAGS,
    WINDOWS,
    frame_arrays,
    write_calvin_split,
    write_frame,
)

from kisa_lerobot.commands.convert_calvin import main
from kisa_lerobot.data.calvin.convert import ConvertCalvinConfig, convert_calvin
from kisa_lerobot.data.calvin.episodes import plan_episodes
from kisa_lerobot.data.calvin.raw import CalvinFormatError, FrameFiles, read_recordings, read_windows


@pytest.fixture(scope="module")
def calvin_dir(tmp_path_factory) -> Path:
    return write_calvin_split(tmp_path_factory.mktemp("calvin"))


@pytest.fixture(scope="module")
def converted(calvin_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("calvin_out") / "training"
    cfg = ConvertCalvinConfig(calvin_dir=str(calvin_dir), split="training", output_dir=str(out), **PLAN_FLAGS)
    return convert_calvin(cfg)


def test_windows_are_cut_into_episodes_by_the_documented_rules(calvin_dir):
    split = calvin_dir / "training"
    windows = read_windows(split)  # CALVIN's pickled dict, through the restricted unpickler
    assert [(w.start, w.end, w.task, w.ann) for w in windows] == [tuple(map(_plain, w)) for w in WINDOWS]
    plan = plan_episodes(windows, read_recordings(split), **PLAN_FLAGS)
    got = [(e.first, e.last, [w.index for w in e.windows]) for e in plan.episodes]
    assert got == EXPECTED_EPISODES
    assert plan.dropped_same_end == 1
    # one long run when gaps up to 11 frames are allowed and episodes may hold 5 subtasks
    loose = plan_episodes(windows, read_recordings(split), max_gap=11, max_subtasks=5)
    assert [(e.first, e.last) for e in loose.episodes] == [(2, 59), (100, 139)]


def _plain(v):
    return v.item() if isinstance(v, np.generic) else v


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (shutil.rmtree, (str(tmp_path / "victim"),))

    (tmp_path / "victim").mkdir()
    split = tmp_path / "training"
    (split / "lang_annotations").mkdir(parents=True)
    arr = np.empty((), dtype=object)
    arr[()] = {"info": {"indx": [(0, 3)]}, "language": {"ann": ["x"], "task": [Evil()]}}
    np.save(split / "lang_annotations" / "auto_lang_ann.npy", arr)  # what np.load(allow_pickle=True) runs
    with pytest.raises(CalvinFormatError, match="auto_lang_ann.npy.*refusing to load"):
        read_windows(split)
    assert (tmp_path / "victim").is_dir()


def test_a_truncated_frame_file_is_named_in_the_error(tmp_path):
    path = write_frame(tmp_path, 7)
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(CalvinFormatError, match=r"episode_0000007\.npz is not a readable \.npz"):
        FrameFiles.detect(tmp_path, 7).read(7)


def test_converted_split_has_calvin_features_and_the_windows_as_subtasks(converted):
    from lerobot.datasets.language_render import active_at

    from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.model.chain_alignment import parse_chain
    from kisa_lerobot.sim.playtable.tasks import TASKS, skill_index_of_task, skill_library

    ds = open_dataset(root=converted)
    feats = ds.meta.features
    assert ds.fps == 30 and ds.meta.total_episodes == len(EXPECTED_EPISODES)
    assert feats["observation.images.static"]["dtype"] == "video"
    assert tuple(feats["observation.images.static"]["shape"]) == (200, 200, 3)
    assert tuple(feats["observation.images.gripper"]["shape"]) == (84, 84, 3)
    assert [
        tuple(feats[k]["shape"]) for k in ("observation.state", "observation.environment_state", "action")
    ] == [
        (15,),
        (24,),
        (7,),
    ]
    # every dimension named in CALVIN's words (robot_obs, scene_obs, rel_actions), Playtable's included
    from kisa_lerobot.sim.playtable.state import SCENE_OBS_NAMES

    names = {k: feats[k]["names"] for k in ("observation.state", "observation.environment_state", "action")}
    assert names["observation.state"][:7] == [
        "tcp_x",
        "tcp_y",
        "tcp_z",
        "tcp_roll",
        "tcp_pitch",
        "tcp_yaw",
        "gripper_opening_width",
    ]
    assert names["observation.state"][7:] == [*(f"arm_joint_{i}" for i in range(1, 8)), "gripper_action"]
    assert names["observation.environment_state"] == list(SCENE_OBS_NAMES)
    assert names["action"] == [
        "d_tcp_x",
        "d_tcp_y",
        "d_tcp_z",
        "d_tcp_roll",
        "d_tcp_pitch",
        "d_tcp_yaw",
        "gripper",
    ]
    library = read_skill_library(converted)
    assert library == skill_library()  # the library Playtable's demos carry: checkpoints are interchangeable

    data = pd.concat(pd.read_parquet(p) for p in sorted((converted / "data").glob("*/*.parquet")))
    data = data.sort_values("index")
    truth = read_annotations(ds)  # what kisa-train and kisa-eval read
    for ep, (first, last, idx) in enumerate(EXPECTED_EPISODES):
        rows = data[data["episode_index"] == ep]
        assert len(rows) == last - first + 1
        for col, key in (("observation.state", "robot_obs"), ("action", "rel_actions")):
            stored = np.stack(rows[col].to_numpy())
            want = np.stack([frame_arrays(f)[key] for f in range(first, last + 1)]).astype(np.float32)
            np.testing.assert_array_equal(stored, want)
        windows = [WINDOWS[i] for i in idx]
        ann = truth[ep]
        assert ann.keyframes.tolist() == [w[1] - first for w in windows]
        assert [s.skill for s in ann.segments] == [skill_index_of_task(w[2]) for w in windows]
        assert ann.segments[0].start == 0 and ann.segments[-1].end == last - first
        persistent = list(rows["language_persistent"].iloc[0])
        ts = rows["timestamp"].to_numpy()
        for seg in ann.segments:  # LeRobot's own renderer sees each window's subtask from its first frame
            assert (
                active_at(float(ts[seg.start]), persistent=persistent, style="subtask")["content"]
                == (library.texts[seg.skill])
            )
        task = ds.meta.episodes[ep]["tasks"][0]
        assert task == ", then ".join(TASKS[w[2]].instruction for w in windows)
        assert parse_chain(task, library.aliases(), ", then ") == [s.skill for s in ann.segments]
    frame = ds[0]  # video decodes (lossy) close to the source frame
    static = frame["observation.images.static"].permute(1, 2, 0).numpy() * 255
    assert np.abs(static - frame_arrays(EXPECTED_EPISODES[0][0])["rgb_static"]).mean() < 8
    meta = json.loads((converted / "meta" / "calvin_episodes.json").read_text())
    assert [[w["annotation_index"] for w in e["windows"]] for e in meta] == [e[2] for e in EXPECTED_EPISODES]
    assert meta[0]["windows"][0]["ann"] == WINDOWS[1][3]


def test_malformed_frame_file_stops_the_run_and_a_rerun_resumes(calvin_dir, converted, tmp_path, capsys):
    """A bad file in rank 1's share: a clear error naming it, no output, no partial shard. Once it is
    fixed, the rerun skips rank 0 (datatrove's completion marker; its frames are deleted to prove
    it) and the result equals the serial conversion."""
    root = tmp_path / "calvin"
    shutil.copytree(calvin_dir, root)
    split = root / "training"
    bad = write_frame(split, 120, {**frame_arrays(120), "rgb_static": np.zeros((100, 100, 3), np.uint8)})
    out = tmp_path / "out"
    flags = {"calvin_dir": str(root), "output_dir": str(out), "executor": "local", "tasks": 2, **PLAN_FLAGS}
    with pytest.raises(SystemExit) as exc:  # the command as a user runs it: one line, no traceback
        main([f"--{k}={v}" for k, v in flags.items()])
    err = capsys.readouterr().err
    assert exc.value.code == 1 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"kisa-convert-calvin: error: {bad}: 'rgb_static' is uint8 (100, 100, 3)"), last
    work = tmp_path / ".out.kisa-work"
    assert not out.exists()
    assert sorted(p.name for p in (work / "shards").iterdir()) == ["shard_00000"]  # no half-written shard
    assert sorted(p.name for p in (work / "logs" / "shards" / "completions").iterdir()) == ["00000"]

    write_frame(split, 120)  # fixed
    for f in range(EXPECTED_EPISODES[0][0] + 1, 60):  # rank 0's frames: a rerun of rank 0 would fail
        (split / f"episode_{f:07d}.npz").unlink()
    assert convert_calvin(ConvertCalvinConfig(split="training", **flags)) == out.resolve()
    assert not work.exists()
    # two shards merged give the serial (one-shard) bytes, except float rounding in per-episode stats
    for name in ("data/chunk-000/file-000.parquet", "meta/info.json", "meta/calvin_episodes.json"):
        assert (out / name).read_bytes() == (converted / name).read_bytes(), name
    for video in sorted((converted / "videos").rglob("*.mp4")):
        assert (out / video.relative_to(converted)).read_bytes() == video.read_bytes()
    episodes = [pd.read_parquet(r / "meta/episodes/chunk-000/file-000.parquet") for r in (out, converted)]
    keep = [c for c in episodes[0].columns if not c.startswith("stats/")]
    pd.testing.assert_frame_equal(episodes[0][keep], episodes[1][keep])
