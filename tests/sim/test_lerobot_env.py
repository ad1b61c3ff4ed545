"""The Playtable LeRobot env plugin: discovery, LeRobot's env factory, its observation pipeline, and a
real `lerobot-eval` run on a (randomly initialised, tiny) ACT checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import NEW_ROLLOUT_OPTION, env_to_policy_features, preprocess_observation
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.sim.playtable.chains import chain_instruction, is_valid_chain, sample_chain, sample_chains

VENV_BIN = Path(sys.executable).parent


def test_plugin_is_discovered_like_lerobot_eval_does():
    register_third_party_plugins()  # what lerobot-eval / lerobot-train call before parsing
    assert "playtable" in EnvConfig.get_known_choices()
    cfg = make_env_config("playtable", static_size=64)
    feats = env_to_policy_features(cfg)
    assert feats["observation.images.static"].shape == (3, 64, 64)
    assert feats["observation.images.gripper"].shape == (3, 84, 84)
    assert feats["observation.state"].shape == (8,)
    assert feats["observation.environment_state"].shape == (24,)
    assert feats["action"].shape == (7,)
    with pytest.raises(ValueError, match="instruction_mode"):
        make_env_config("playtable", instruction_mode="whole")


def test_make_env_chain_per_seed_and_preprocess_observation():
    register_third_party_plugins()
    cfg = make_env_config("playtable", static_size=64, subtask_steps=3)
    vec = make_env(cfg, n_envs=2, use_async_envs=False)["playtable"][0]
    try:
        obs, _ = vec.reset(seed=[5, 6], options={NEW_ROLLOUT_OPTION: True})
        # Each episode is the chain sampled from its seed; the task string is its whole instruction.
        chains = vec.get_attr("chain")
        for s, (state, tasks) in zip((5, 6), chains, strict=True):
            assert (state, tasks) == sample_chain(np.random.default_rng(s), 5)
            assert is_valid_chain(state, tasks)
        assert list(vec.call("task_description")) == [chain_instruction(t) for _, t in chains]
        assert vec.call("_max_episode_steps")[0] == 5 * 3
        for step in range(4):
            batch = preprocess_observation(obs)
            assert batch["observation.images.static"].shape == (2, 3, 64, 64)
            assert batch["observation.images.gripper"].shape == (2, 3, 84, 84)
            assert batch["observation.state"].shape == (2, 8)
            assert batch["observation.environment_state"].shape == (2, 24)
            assert (
                0.0
                <= float(batch["observation.images.static"].min())
                <= float(batch["observation.images.static"].max())
                <= 1.0
            )
            obs, _, terminated, truncated, info = vec.step(np.zeros((2, 7), np.float32))
            # Doing nothing fails the first subtask exactly when its 3-step budget is used up.
            assert not terminated.any()
            assert truncated.all() == (step >= 2)
        assert not any(info["final_info"]["is_success"])
    finally:
        vec.close()


@pytest.fixture(scope="module")
def tiny_act(tmp_path_factory):
    """A randomly initialised, tiny ACT policy for Playtable's features, saved like a checkpoint."""
    import torch
    from lerobot.configs import FeatureType
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot_env_playtable import PlaytableEnvConfig

    torch.manual_seed(0)
    feats = env_to_policy_features(PlaytableEnvConfig(static_size=64, gripper_camera=False))
    cfg = ACTConfig(
        input_features={k: v for k, v in feats.items() if v.type is not FeatureType.ACTION},
        output_features={k: v for k, v in feats.items() if v.type is FeatureType.ACTION},
        pretrained_backbone_weights=None,  # never download
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        use_vae=False,
        chunk_size=5,
        n_action_steps=5,
        device="cpu",
    )
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=None)
    ckpt = tmp_path_factory.mktemp("act") / "ckpt"
    policy.save_pretrained(ckpt)
    pre.save_pretrained(ckpt)
    post.save_pretrained(ckpt)
    return policy, pre, post, ckpt


def test_lerobot_policy_drives_our_evaluator(tiny_act):
    """LeRobotPolicyAdapter: a LeRobot policy under our CALVIN protocol, slots reset independently."""
    from kisa_lerobot.sim.playtable.evaluation import LeRobotPolicyAdapter, evaluate, make_vec_env

    policy, pre, post, _ = tiny_act
    chains = sample_chains(3, seed=2)
    vec = make_vec_env(
        2, use_async=False, env_kwargs={"static_size": 64, "gripper_camera": False}, subtask_steps=7
    )
    try:
        adapter = LeRobotPolicyAdapter(policy, vec.num_envs, pre, post)
        r = evaluate(adapter, vec, chains, seed=0, progress=False)
        # ACT plans n_action_steps=5 actions and queues 4; resetting slot 1 empties only its queue.
        obs, _ = vec.reset(seed=[0, 1])
        adapter.reset([0, 1])
        actions = adapter.act(obs, ["open the drawer", "close the drawer"])
        assert actions.shape == (2, 7) and np.isfinite(actions).all()
        adapter.reset([1])
        assert [len(p._action_queue) for p in adapter.policies] == [4, 0]
    finally:
        vec.close()
    assert r.num_chains == 3 and r.avg_len == 0.0
    assert all(c.steps == 7 for c in r.chains)


def test_lerobot_eval_runs_on_the_plugin(tmp_path, tiny_act):
    """A real lerobot-eval subprocess: plugin discovery, env creation, rollouts, metrics."""
    ckpt = tiny_act[3]
    out = tmp_path / "eval"
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    cmd = [
        str(VENV_BIN / "lerobot-eval"),
        f"--policy.path={ckpt}",
        "--policy.device=cpu",
        "--env.type=playtable",
        "--env.static_size=64",
        "--env.gripper_camera=false",
        "--env.subtask_steps=3",
        "--eval.n_episodes=2",
        "--eval.batch_size=2",
        "--eval.use_async_envs=false",
        f"--output_dir={out}",
        "--seed=7",
    ]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads((out / "eval_info.json").read_text())
    overall = info["overall"]
    assert overall["n_episodes"] == 2
    assert overall["pc_success"] == 0.0  # an untrained policy with 3 steps per subtask finishes no chain
