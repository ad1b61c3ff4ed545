"""Variation levels, the second embodiment and the held-out compositions of the generalisation
splits, on real physics and real rendering."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from kisa_lerobot.sim.playtable.env import PlaytableEnv
from kisa_lerobot.sim.playtable.experts import run_expert, sample_trial
from kisa_lerobot.sim.playtable.scene import BlockGeometry
from kisa_lerobot.sim.playtable.state import SymbolicState
from kisa_lerobot.sim.playtable.tasks import CATEGORIES, completed_tasks
from kisa_lerobot.sim.playtable.variation import DEFAULT_APPEARANCE, LEVELS, Appearance, variation_level

START = SymbolicState(red_block="table", blue_block="table", pink_block="slider_left")
APPEARANCE = {f.name for f in fields(Appearance)}
# What each level may change: appearance fields, "geometry" (block shapes / sizes) and "state" (the
# physical scene at reset).
NAMES = {
    "shades": {"block_rgb"},
    "colors": {"block_rgb"},
    "shapes": {"geometry", "state"},
    "furniture": {"desk_rgb", "drawer_rgb", "cabinet_rgb", "texture"},
    "lighting": {"light_dir", "light_diffuse", "ambient"},
    "camera": {"camera_dpos", "camera_dangle"},
    "placement": {"state"},
    "all": APPEARANCE | {"geometry", "state"},
    "training": {"block_rgb", "desk_rgb", "drawer_rgb", "cabinet_rgb", "light_diffuse", "ambient"}
    | {"geometry", "state"},
}


def _reset(env, seed):
    obs, _ = env.reset(seed=seed, options={"initial_state": START})
    return obs


def test_each_level_changes_what_it_names_and_nothing_else():
    assert set(NAMES) == set(LEVELS) - {"none"}
    seeds = (0, 1, 2)
    plain = PlaytableEnv(static_size=48, gripper_camera=False)
    base = [_reset(plain, s) for s in seeds]
    plain.close()
    for level, names in NAMES.items():
        env = PlaytableEnv(static_size=48, gripper_camera=False, variation=level)
        changed = set()
        for seed, ref in zip(seeds, base, strict=True):
            obs = _reset(env, seed)
            draw = env.scene_draw
            changed |= {
                f for f in APPEARANCE if getattr(draw.appearance, f) != getattr(DEFAULT_APPEARANCE, f)
            }
            if any(g != BlockGeometry() for g in draw.block_geoms.values()):
                changed.add("geometry")
            if not (
                np.array_equal(obs["environment_state"], ref["environment_state"])
                and np.array_equal(obs["agent_pos"], ref["agent_pos"])
            ):
                changed.add("state")
            assert not np.array_equal(obs["pixels"]["static"], ref["pixels"]["static"]), (level, seed)
            assert (
                _reset(env, seed)["pixels"]["static"].tobytes() == obs["pixels"]["static"].tobytes()
            )  # seeded
        env.close()
        assert changed == names, level
    with pytest.raises(ValueError, match="variation level"):
        variation_level("shades+sparkles")


def test_the_training_level_shares_no_value_with_the_test_looks():
    """Training demos under `training` vary, yet L1 (`all`) stays unseen: no colour, size or light
    level of it is drawn by any other level or is the training look."""
    train, test = LEVELS["training"], LEVELS["all"]
    plain = DEFAULT_APPEARANCE
    for block, pool in train.block_colors.items():
        assert not set(pool) & (set(test.block_colors[block]) | {plain.block_rgb[block]}), block
    for name, default in (
        ("desk", plain.desk_rgb),
        ("drawer", plain.drawer_rgb),
        ("cabinet", plain.cabinet_rgb),
    ):
        pool = getattr(train, f"{name}_colors")
        assert pool and not set(pool) & (set(getattr(test, f"{name}_colors")) | {default}), name
    assert not set(train.block_sizes) & (set(test.block_sizes) | {BlockGeometry().size})
    assert train.block_shapes is None and train.textures is None  # cylinders and textures are L1's
    for name, default in (("light_intensity", plain.light_diffuse), ("ambient", plain.ambient)):
        (lo, hi), (tlo, thi) = getattr(train, name), getattr(test, name)
        assert lo > max(thi, default) or hi < min(tlo, default), name
    assert not train.camera_pos_jitter and train.place_bands is None


def test_appearance_levels_leave_the_physics_bit_identical():
    """The same seed under every appearance factor at once gives the very same expert run."""
    appearance = "shades+colors+furniture+lighting+camera"

    def run(level):
        env = PlaytableEnv(render=False, variation=level)
        rng = np.random.default_rng(3)
        state, prereq, task = sample_trial("place", rng)
        env.reset(seed=3, options={"initial_state": state, "tasks": prereq + [task]})
        trace = []
        for t in prereq + [task]:
            assert run_expert(env, t, rng, on_step=lambda a, i: trace.append(env.scene_obs()))[0]
        env.close()
        return np.array(trace)

    np.testing.assert_array_equal(run("none"), run(appearance))


@pytest.mark.parametrize(("level", "embodiment"), [("shapes", "hand"), ("placement", "hand"), ("all", "arm")])
def test_experts_succeed_under_variation_and_the_second_embodiment(level, embodiment):
    """One seeded trial of every task category; the oracle reports exactly the task. The appearance
    levels leave the physics bit-identical (the test above), so the levels that change what the
    experts touch are tested apart, and every factor at once on the second embodiment."""
    env = PlaytableEnv(render=False, variation=level, embodiment=embodiment)
    for i, category in enumerate(CATEGORIES):
        rng = np.random.default_rng(900 + i)
        state, prereq, task = sample_trial(category, rng)
        env.reset(seed=900 + i, options={"initial_state": state, "tasks": prereq + [task]})
        for t in prereq:
            assert run_expert(env, t, rng)[0], f"prerequisite {t} of {task} failed ({level}, {embodiment})"
        start = env.scene_info()
        ok, steps = run_expert(env, task, rng)
        assert ok and steps <= 180, f"{task} failed under {level} / {embodiment}"
        assert completed_tasks(start, env.scene_info()) == [task]
    env.close()


def test_second_embodiment_looks_different_with_the_same_tasks():
    hand = PlaytableEnv(static_size=48, gripper_camera=True)
    arm = PlaytableEnv(static_size=48, gripper_camera=True, embodiment="arm")
    a, b = _reset(hand, 4), _reset(arm, 4)
    np.testing.assert_allclose(a["environment_state"], b["environment_state"], atol=2e-3)  # same scene
    for cam in ("static", "gripper"):
        assert np.abs(a["pixels"][cam].astype(float) - b["pixels"][cam]).mean() > 5, cam
    assert arm.embodiment.robot_type == "playtable_arm"
    hand.close()
    arm.close()
    with pytest.raises(ValueError, match="embodiment"):
        PlaytableEnv(render=False, embodiment="tentacle")


def test_held_out_compositions_are_never_drawn_and_always_required():
    from kisa_lerobot.sim.playtable.splits import L2_PAIRS, contains_composition, draw_chain

    rng = np.random.default_rng(0)
    plain = [draw_chain(rng, int(rng.integers(6, 11)))[1] for _ in range(30)]
    assert sum(contains_composition(c, L2_PAIRS) for c in plain) >= 3  # they are common otherwise
    rng = np.random.default_rng(0)
    for _ in range(25):
        _, chain = draw_chain(rng, int(rng.integers(2, 11)), exclude=L2_PAIRS)
        assert not contains_composition(chain, L2_PAIRS)
        _, chain = draw_chain(rng, int(rng.integers(2, 11)), require=L2_PAIRS)
        assert contains_composition(chain, L2_PAIRS)
