"""Shared fixtures of the Playtable tests. MUJOCO_GL must be set before mujoco is first imported."""

import os

os.environ["MUJOCO_GL"] = "egl"

import numpy as np  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def physics_env():
    """A render-free env shared by the physics-only tests (compiling + creating it once saves time)."""
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(render=False)
    yield env
    env.close()


@pytest.fixture(scope="session")
def camera_env():
    """An env with both cameras."""
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=128, gripper_camera=True)
    yield env
    env.close()


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def one_torch_thread():
    """One intra-op torch thread: on the project's 2 shared cores a second one makes each small
    forward wait on the other (measured 25x slower per LCBC step under load)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
