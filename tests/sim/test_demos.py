"""Playtable demo generation: real experts in real physics, written as real LeRobot datasets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kisa_lerobot.sim.playtable import demos
from kisa_lerobot.sim.playtable.chains import eval_chain_keys, eval_chain_overlap, join_instructions
from kisa_lerobot.sim.playtable.demos import DemoConfig, generate_demos, generate_with_retries
from kisa_lerobot.sim.playtable.state import SymbolicState
from kisa_lerobot.sim.playtable.tasks import TASKS


def small_config(tmp_path, **kw) -> DemoConfig:
    base = dict(
        output_dir=str(tmp_path / "demos"),
        train_episodes=2,
        test_episodes=1,
        min_tasks=2,
        max_tasks=3,
        static_size=48,
        gripper_camera=False,
        shard_size=1,
        workers=1,
        contact_sheet=True,
    )
    base.update(kw)
    return DemoConfig(**base)


@pytest.fixture(scope="module")
def small_env():
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=48, gripper_camera=False)
    yield env
    env.close()


def test_episode_is_deterministic_for_a_seed(small_env, tmp_path):
    cfg = small_config(tmp_path)
    a = generate_with_retries(small_env, cfg, "train", 3)
    b = generate_with_retries(small_env, cfg, "train", 3)
    assert a.tasks == b.tasks and a.keyframes == b.keyframes
    np.testing.assert_array_equal(a.static, b.static)
    np.testing.assert_array_equal(a.environment_state, b.environment_state)
    np.testing.assert_array_equal(a.action, b.action)
    c = generate_with_retries(small_env, cfg, "test", 3)
    assert not np.array_equal(a.environment_state[0], c.environment_state[0])  # disjoint seed streams


def test_keyframes_are_where_the_oracle_reports_done(small_env, tmp_path):
    from kisa_lerobot.sim.playtable.tasks import task_success

    rec = generate_with_retries(small_env, small_config(tmp_path), "train", 5)
    assert rec.keyframes[-1] == rec.length - 1
    assert all(a < b for a, b in zip(rec.keyframes, rec.keyframes[1:], strict=False))
    # replay the recorded actions: every subtask becomes done exactly at its keyframe
    small_env.reset(seed=rec.seed, options={"initial_state": rec.initial_state, "tasks": rec.tasks})
    start = small_env.unwrapped.scene_info()
    done_at = []
    for t in range(rec.length - 1):
        _, _, _, _, info = small_env.step(rec.action[t])
        if info["subtask_success"]:
            done_at.append(t + 1)
            now = small_env.unwrapped.scene_info()
            assert task_success(rec.tasks[len(done_at) - 1], start, now)
            start = now
    assert done_at == rec.keyframes


def test_generated_dataset_loads_and_ground_truth_round_trips(tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kisa_lerobot.data import read_annotations, read_skill_library
    from kisa_lerobot.sim.playtable.tasks import skill_index_of_task, skill_library

    cfg = small_config(tmp_path)
    real_write = demos._write_shard
    calls = []

    def interrupted(records, cfg_, path, **kw):
        calls.append(path.name)
        if path.name == "shard_00001":
            raise KeyboardInterrupt  # the run dies while writing the second train shard
        real_write(records, cfg_, path, **kw)

    monkeypatch.setattr(demos, "_write_shard", interrupted)
    with pytest.raises(KeyboardInterrupt):
        generate_demos(cfg)
    shards = tmp_path / "demos" / ".train.work" / "shards"
    assert sorted(p.name for p in shards.iterdir() if not p.name.startswith(".")) == ["shard_00000"]
    assert not (tmp_path / "demos" / "train").exists()

    calls.clear()
    monkeypatch.setattr(
        demos, "_write_shard", lambda r, c, p, **kw: (calls.append(p.name), real_write(r, c, p, **kw))
    )
    paths = generate_demos(cfg)
    assert calls == ["shard_00001", "shard_00000"]  # resumed train shard 1, then the test split
    assert set(paths) == {"train", "test"}

    ds = LeRobotDataset("local/playtable_demos_train", root=paths["train"], video_backend="pyav")
    assert ds.num_episodes == 2
    item = ds[0]
    assert item[demos.STATIC_KEY].shape == (3, 48, 48)
    for key in ("observation.state", "observation.environment_state", "action", "skill_index", "keyframe"):
        assert key in item
    from kisa_lerobot.sim.playtable.state import ACTION_NAMES, ROBOT_OBS_NAMES, SCENE_OBS_NAMES

    for key, names in (
        ("observation.state", ROBOT_OBS_NAMES),
        ("observation.environment_state", SCENE_OBS_NAMES),
        ("action", ACTION_NAMES),
    ):  # every dimension named, in both splits (the oracle's annotation keeps them)
        assert ds.meta.features[key]["names"] == list(names), key
        assert LeRobotDataset("local/t", root=paths["test"], video_backend="pyav").meta.features[key][
            "names"
        ] == list(names)
    summaries = json.loads((paths["train"] / demos.EPISODES_META_FILE).read_text())
    ann = read_annotations(ds)
    assert read_skill_library(paths["train"]) == skill_library()
    # no duplicated or missing episodes: the resumed dataset equals a direct generation of each episode
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=48, gripper_camera=False)
    for ep, s in enumerate(summaries):
        direct = generate_with_retries(env, cfg, "train", ep)
        assert s["tasks"] == direct.tasks and s["keyframes"] == direct.keyframes
        assert ann[ep].keyframes.tolist() == s["keyframes"]
        assert [seg.skill for seg in ann[ep].segments] == [skill_index_of_task(t) for t in s["tasks"]]
        # labelled with one training phrasing per subtask (CALVIN's training annotations)
        assert s["instructions"] == direct.instructions
        assert all(p in TASKS[t].instructions for p, t in zip(s["instructions"], s["tasks"], strict=True))
        assert ds[episode_range(ds, ep)[0]]["task"] == join_instructions(s["instructions"])
        states = np.stack(
            [ds[int(i)]["observation.environment_state"].numpy() for i in range(*episode_range(ds, ep))]
        )
        np.testing.assert_allclose(states, direct.environment_state, atol=1e-6)
        # every recorded frame is in the video, in order (lossy AV1: close, not equal)
        lo, hi = episode_range(ds, ep)
        for t in (0, (hi - lo) // 2, hi - lo - 1):
            decoded = ds[lo + t][demos.STATIC_KEY].numpy().transpose(1, 2, 0) * 255
            assert np.abs(decoded - direct.static[t]).mean() < 6.0, (ep, t)
    env.close()
    # image stats (0-1, per channel) from the sampled, strided frames agree with the frames themselves
    stats = ds.meta.stats[demos.STATIC_KEY]
    assert stats["mean"].shape == (3, 1, 1) and stats["std"].shape == (3, 1, 1)
    np.testing.assert_allclose(stats["mean"].ravel(), direct.static.mean(axis=(0, 1, 2)) / 255, atol=0.05)
    assert ds.meta.tasks is not None and len(ds.meta.tasks) >= 1
    # no held-out evaluation phrasing occurs in any task string of the demos
    held_out = [p for t in TASKS.values() for p in t.eval_instructions]
    for split in paths.values():
        for text in LeRobotDataset("local/x", root=split, video_backend="pyav").meta.tasks.index:
            assert not any(h in text for h in held_out), text
    assert (tmp_path / "demos" / "contact_sheet.png").stat().st_size > 10_000


def episode_range(ds, ep: int) -> tuple[int, int]:
    row = ds.meta.episodes[ep]
    return int(row["dataset_from_index"]), int(row["dataset_to_index"])


def test_two_workers_give_the_same_episodes(tmp_path):
    """Shards generated in parallel worker processes hold exactly the episodes their seeds define
    (here with the h264 camera codec, which LeRobot records and decodes like its default AV1)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg = small_config(
        tmp_path, test_episodes=0, workers=2, contact_sheet=False, max_tasks=2, video_codec="h264"
    )
    paths = generate_demos(cfg)
    summaries = json.loads((paths["train"] / demos.EPISODES_META_FILE).read_text())
    info = json.loads((paths["train"] / "meta" / "info.json").read_text())
    assert info["features"][demos.STATIC_KEY]["info"]["video.codec"] == "h264"
    ds = LeRobotDataset("local/playtable_demos_train", root=paths["train"], video_backend="pyav")
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=48, gripper_camera=False)
    try:
        for ep, s in enumerate(summaries):
            direct = generate_with_retries(env, cfg, "train", ep)
            assert (s["tasks"], s["keyframes"], s["seed"]) == (direct.tasks, direct.keyframes, direct.seed)
            lo, hi = episode_range(ds, ep)
            decoded = ds[hi - 1][demos.STATIC_KEY].numpy().transpose(1, 2, 0) * 255
            assert np.abs(decoded - direct.static[-1]).mean() < 6.0, ep
    finally:
        env.close()
    with pytest.raises(ValueError, match="video_codec"):
        generate_demos(small_config(tmp_path / "bad", video_codec="mjpeg"))


def test_articulated_perturbed_demos(tmp_path):
    """A task subset with DART-style execution: chains draw only from the subset, the library holds
    only its skills, the ground truth indexes that library, and generation stays seeded."""
    from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.sim.playtable.env import PlaytableEnv
    from kisa_lerobot.sim.playtable.tasks import skill_index_of_task, skill_library, task_set

    tasks = task_set("articulated")
    cfg = small_config(
        tmp_path,
        test_episodes=0,
        task_set="articulated",
        perturb_actions=0.3,
        contact_sheet=False,
        allow_eval_chains=True,  # kept, and reported
    )
    paths = generate_demos(cfg)
    assert read_skill_library(paths["train"]) == skill_library(tasks)
    summaries = json.loads((paths["train"] / demos.EPISODES_META_FILE).read_text())
    keys = eval_chain_keys(demos.eval_chain_list(cfg))
    overlaps = [eval_chain_overlap(SymbolicState(**s["initial_state"]), s["tasks"], keys) for s in summaries]
    assert [s["eval_overlap"] for s in summaries] == overlaps
    assert demos.eval_overlap_report(paths["train"]) == {
        "episodes": 2,
        "overlapping": sum(k > 0 for k in overlaps),
        "whole_chain": sum(k >= 5 for k in overlaps),
    }
    ann = read_annotations(open_dataset(None, root=paths["train"]))
    env = PlaytableEnv(static_size=48, gripper_camera=False)
    for ep, s in enumerate(summaries):
        assert set(s["tasks"]) <= set(tasks)
        assert [seg.skill for seg in ann[ep].segments] == [skill_index_of_task(t, tasks) for t in s["tasks"]]
        direct = generate_with_retries(env, cfg, "train", ep)
        assert s["tasks"] == direct.tasks and s["keyframes"] == direct.keyframes  # seeded
    with pytest.raises(ValueError, match="articulated"):
        generate_demos(small_config(tmp_path / "bad", task_set="doors"))


def test_balanced_shard_size_finishes_uneven_splits_sooner():
    # 48 + 12 episodes on 2 workers: shards of 10 end after 30 + 10 episode-times, shards of 6
    # after 24 + 6 (the quick study preset's labelled set)
    assert demos.balanced_shard_size([48, 12], workers=2) == 6
    assert demos.balanced_shard_size([100, 0], workers=2) == 10  # already even: the largest size
    assert demos.balanced_shard_size([3, 1], workers=2) == 2  # (2, 1) + (1) beats (3) + (1)
    assert demos.balanced_shard_size([7], workers=1) == 10  # one worker: fewest shards
    with pytest.raises(ValueError, match="workers"):
        demos.balanced_shard_size([4], workers=0)


def test_variation_embodiment_and_held_out_compositions_are_recorded(tmp_path):
    """A test split of the generalisation study: every demo holds a held-out composition, the scene
    is drawn from the level and shown by the second embodiment, and the dataset says so."""
    from kisa_lerobot.sim.playtable.splits import L2_PAIRS, contains_composition
    from kisa_lerobot.sim.playtable.variation import LEVELS

    cfg = small_config(
        tmp_path,
        train_episodes=0,
        test_episodes=2,
        max_tasks=2,
        static_size=32,
        variation="colors",
        embodiment="arm",
        compositions="l2",
        held_out="require",
    )
    paths = generate_demos(cfg)
    root = paths["test"]
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["robot_type"] == "playtable_arm"
    scene = json.loads((root / demos.SCENE_META_FILE).read_text())
    assert (scene["variation"], scene["embodiment"], scene["split"]) == ("colors", "arm", "test")
    assert sorted(map(tuple, scene["required_compositions"])) == sorted(L2_PAIRS)
    pools = LEVELS["colors"].block_colors
    for s in json.loads((root / demos.EPISODES_META_FILE).read_text()):
        assert contains_composition(s["tasks"], L2_PAIRS), s["tasks"]
        for color, block in s["scene"]["blocks"].items():
            assert tuple(block["rgb"]) in pools[color]
    assert (tmp_path / "demos" / "scene_sheet_test.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match="variation level"):
        generate_demos(small_config(tmp_path / "bad", variation="glitter"))
    with pytest.raises(ValueError, match="composition set"):
        generate_demos(small_config(tmp_path / "bad", compositions="l9"))


def test_held_out_merge_drops_the_held_out_compositions_quietly(tmp_path, capfd):
    """The merge of splits generated before a composition was held out (playtable_holdout): the
    episodes holding one are dropped, the rest merged with their Playtable meta, and LeRobot's video
    concatenation prints nothing of FFmpeg's."""
    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.sim.playtable.splits import HoldOutConfig, hold_out_compositions

    small = dict(max_tasks=2, static_size=32, compositions="l2", contact_sheet=False)
    held = generate_demos(
        small_config(tmp_path / "a", train_episodes=0, test_episodes=2, held_out="require", **small)
    )
    kept = generate_demos(small_config(tmp_path / "b", train_episodes=2, test_episodes=0, **small))
    capfd.readouterr()
    res = hold_out_compositions(
        HoldOutConfig(sources=[str(kept["train"]), str(held["test"])], output_dir=str(tmp_path / "merged"))
    )
    assert (res["kept"], res["dropped"]) == (2, 2)
    assert open_dataset(None, root=tmp_path / "merged").meta.total_episodes == 2
    summaries = json.loads((tmp_path / "merged" / demos.EPISODES_META_FILE).read_text())
    assert [s["source_episode"] for s in summaries] == [0, 1]
    out = capfd.readouterr()
    assert "moov atom" not in out.out + out.err
    with pytest.raises(ValueError, match="nothing is left to merge"):
        hold_out_compositions(HoldOutConfig(sources=[str(held["test"])], output_dir=str(tmp_path / "none")))


def test_an_expert_whose_precondition_the_scene_breaks_redraws_the_episode():
    """Test episode 17 of seed 9000003 with the arm: its seventh task, stack_block, finds no block
    alone on the table (the symbolic chain allowed it, the physics before left the blocks otherwise);
    `kisa-playtable-demos --test_episodes=40 --embodiment=arm --seed=9000003` used to die on it."""
    from kisa_lerobot.sim.playtable.demos import DemoFailedError, episode_seed, generate_episode
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    cfg = DemoConfig(seed=9000003, embodiment="arm", static_size=32, gripper_camera=False)
    env = PlaytableEnv(static_size=32, gripper_camera=False, embodiment="arm")
    try:
        with pytest.raises(DemoFailedError, match="stack_block: no block rests alone on the table"):
            generate_episode(env, episode_seed(cfg.seed, "test", 17, 0), cfg)
        record = generate_with_retries(env, cfg, "test", 17)  # the next attempt's chain
    finally:
        env.close()
    assert record.seed != episode_seed(cfg.seed, "test", 17, 0)
    assert len(record.keyframes) == len(record.tasks) >= cfg.min_tasks


def test_partway_drawer_demos_start_the_drawer_partway(small_env, tmp_path):
    """partway_drawer=1: every episode's drawer starts inside the part-way range of its start state
    (recorded in the episode's scene); 0, the default, leaves it at the end of its range."""
    from kisa_lerobot.sim.playtable.env import partway_drawer_range
    from kisa_lerobot.sim.playtable.state import DRAWER

    for share in (0.0, 1.0):
        cfg = small_config(tmp_path, task_set="articulated", partway_drawer=share)
        for index in range(2):
            rec = generate_with_retries(small_env, cfg, "train", index)
            q = float(rec.environment_state[0][DRAWER])
            if share:
                lo, hi = partway_drawer_range(rec.initial_state)
                assert lo - 2e-3 <= q <= hi + 2e-3 and q == pytest.approx(rec.scene["drawer_start"], abs=2e-3)
            else:
                assert "drawer_start" not in rec.scene
                assert q == pytest.approx(0.0 if rec.initial_state.drawer == "closed" else 0.2, abs=2e-3)
