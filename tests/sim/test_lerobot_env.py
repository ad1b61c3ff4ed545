"""The Playtable LeRobot env plugin: discovery, LeRobot's env factory, its observation pipeline, and a
real `lerobot-eval` run on a (randomly initialised, tiny) ACT checkpoint, on the installed LeRobot
(0.6: `create_envs`, 0.7: `sim_settings()`; CI runs this file on both)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import lerobot.envs.utils as env_utils
import numpy as np
import pytest
from lerobot.envs.configs import EnvConfig
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import env_to_policy_features
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.lerobot_compat import ENVS_FROM_SIM_SETTINGS
from kisa_lerobot.sim.playtable.chain_protocol import chain_results, chain_results_from
from kisa_lerobot.sim.playtable.chains import chain_instruction, is_valid_chain, sample_chain, sample_chains

VENV_BIN = Path(sys.executable).parent


def only_env(envs: dict):
    """make_env's one vector env: {"playtable": {0: env}} on 0.6, {"Playtable-v0": {0: env}} on 0.7."""
    ((suite,),) = [tuple(envs)]
    return envs[suite][0]


def chain_envs(vec) -> list:
    """The `ChainEpisode`s of an in-process vector env from LeRobot's make_env (tests look inside)."""
    if ENVS_FROM_SIM_SETTINGS:
        return list(vec._envs)
    return [frozen.env for frozen in vec.env.envs]  # 0.6: each in LeRobot's FreezeAfterEpisodeEnd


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
    vec = only_env(make_env(cfg, n_envs=2, use_async_envs=False))
    try:
        obs, _ = vec.reset(seed=[5, 6])
        # Each episode is the chain sampled from its seed; the task string is its whole instruction.
        chains = [env.chain for env in chain_envs(vec)]
        for s, (state, tasks) in zip((5, 6), chains, strict=True):
            assert (state, tasks) == sample_chain(np.random.default_rng(s), 5)
            assert is_valid_chain(state, tasks)
        assert list(vec.call("task_description")) == [chain_instruction(t) for _, t in chains]
        assert vec.call("_max_episode_steps")[0] == 5 * 3
        # what lerobot-eval's rollout does with the env's observations, on either release
        canonical = vec.metadata.get("canonical_observations", False)
        prepare = env_utils.prepare_canonical_observation if canonical else env_utils.preprocess_observation
        for step in range(4):
            batch = prepare(obs)
            assert batch["observation.images.static"].shape == (2, 3, 64, 64)
            assert batch["observation.images.gripper"].shape == (2, 3, 84, 84)
            assert 0.0 <= float(batch["observation.images.static"].min())
            assert float(batch["observation.images.static"].max()) <= 1.0
            assert batch["observation.state"].shape == (2, 8)
            assert batch["observation.environment_state"].shape == (2, 24)
            obs, _, terminated, truncated, info = vec.step(np.zeros((2, 7), np.float32))
            # Doing nothing fails the first subtask exactly when its 3-step budget is used up.
            assert not terminated.any()
            assert truncated.all() == (step >= 2)
            assert list(info["metrics"]["subtasks_done"]) == [0.0, 0.0]
        assert not any(info.get("final_info", info)["is_success"])
    finally:
        vec.close()


def test_lerobot_07_describes_the_env_with_named_dimensions():
    """0.7's sim settings: relative actions at 15 Hz, CALVIN's names for the state and action."""
    from kisa_lerobot.sim.playtable.state import ACTION_NAMES, ROBOT_OBS_NAMES

    register_third_party_plugins()
    cfg = make_env_config("playtable", static_size=32, gripper_camera=False, subtask_steps=2)
    settings = cfg.sim_settings()
    assert settings["fps"] == 15 and settings["control_mode"] == "delta"
    assert settings["state_names"] == list(ROBOT_OBS_NAMES) and settings["action_names"] == list(ACTION_NAMES)
    if not ENVS_FROM_SIM_SETTINGS:
        return  # 0.6 has no descriptor; the rest is 0.7's
    vec = only_env(make_env(cfg, n_envs=1, use_async_envs=False))
    try:
        names = {f.name: f.names for f in vec.descriptor.features}
        assert names["observation.state"] == ROBOT_OBS_NAMES
        assert vec.descriptor.action_feature.names == ACTION_NAMES
        assert vec.descriptor.max_episode_steps == 5 * 2
    finally:
        vec.close()


def test_lerobot_07_refuses_subtask_mode_in_worker_processes():
    """In 0.7 a worker's instruction reaches the policy only at reset: subtask mode needs envs in-process."""
    if not ENVS_FROM_SIM_SETTINGS:
        pytest.skip("LeRobot 0.6's async vector env reads the instruction every step")
    register_third_party_plugins()
    cfg = make_env_config(
        "playtable", static_size=16, gripper_camera=False, instruction_mode="subtask", subtask_steps=2
    )
    with pytest.raises(RuntimeError, match="use_async_envs=false"):
        vec = only_env(make_env(cfg, n_envs=2, use_async_envs=True))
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
    """A real lerobot-eval subprocess in CALVIN's subtask mode: plugin discovery, env creation,
    rollouts, metrics (on 0.7 each episode's subtasks done in eval_info.json)."""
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
        "--env.instruction_mode=subtask",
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
    if ENVS_FROM_SIM_SETTINGS:
        assert chain_results(info, 5) == {"num_chains": 2, "success_at": [0.0] * 5, "avg_len": 0.0}


def test_lerobot_eval_in_subtask_mode_resets_per_subtask_and_reports_success_at_k(caplog, one_torch_thread):
    """LeRobot's own eval_policy on the plugin in CALVIN's subtask mode, with a real LCBC policy whose
    actions are replaced by the scripted experts' (so subtasks get done): the policy's history
    restarts exactly when a slot's instruction moves to the next subtask, the instructions are the
    held-out phrasings, and the env reports success at 1..3 matching lerobot-eval's per-episode
    summed rewards."""
    import logging

    import torch
    from lerobot.envs.factory import make_env_pre_post_processors
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.scripts.lerobot_eval import eval_policy

    from kisa_lerobot.sim.playtable.tasks import TASKS
    from kisa_lerobot.study.rollout import untrained_policy

    register_third_party_plugins()
    cfg = make_env_config(
        "playtable",
        static_size=16,
        gripper_camera=False,
        instruction_mode="subtask",
        chain_length=3,
        task_set="articulated",
        subtask_steps=70,
    )
    vec = only_env(make_env(cfg, n_envs=2, use_async_envs=False))
    policy = untrained_policy("lcbc")
    pre, post = make_pre_post_processors(policy.config, dataset_stats=None)
    env_pre, env_post = make_env_pre_post_processors(env_cfg=cfg, policy_cfg=policy.config)
    lcbc_select = policy.select_action
    seen = []

    def expert_driven(batch, **kwargs):
        lcbc_select(batch)  # LCBC's own history update, what lerobot-eval's rollout drives
        seen.append((list(batch["task"]), policy.history.steps.tolist()))
        return torch.from_numpy(np.stack([env.expert_action() for env in chain_envs(vec)]))

    policy.select_action = expert_driven
    try:
        info = eval_policy(vec, policy, env_pre, env_post, pre, post, n_episodes=2, start_seed=11)
        chains = [env.chain for env in chain_envs(vec)]
    finally:
        with caplog.at_level(logging.INFO, logger="kisa_lerobot.sim.playtable.chain_protocol"):
            vec.close()
    done = [int(e["sum_reward"]) for e in info["per_episode"]]
    if ENVS_FROM_SIM_SETTINGS:  # 0.7 keeps each episode's last `subtasks_done` metric
        assert [e["metrics"]["subtasks_done"] for e in info["per_episode"]] == done
        assert chain_results(info, 3) == chain_results_from(done, 3)
    else:  # 0.6: the env's wrapper counts the chains and logs CALVIN's figures when closed
        assert vec.results() == chain_results_from(done, 3)
        assert "success at 1: " in caplog.text and "subtask instructions" in caplog.text
    restarts = 0
    for slot, (_, tasks) in enumerate(chains):
        told = [s[0][slot] for s in seen]
        steps = [s[1][slot] for s in seen]
        held_out = [TASKS[t].eval_instructions[0] for t in tasks]
        assert told[0] == held_out[0] and set(told) <= set(held_out)
        assert steps[0] == 1  # steps since the slot's history (re)started, counted after each action
        for t in range(1, len(told)):
            if told[t] != told[t - 1]:  # the next subtask's instruction: the history starts over
                assert held_out.index(told[t]) == held_out.index(told[t - 1]) + 1
                assert steps[t] == 1
                restarts += 1
            else:
                assert steps[t] == steps[t - 1] + 1
    assert restarts >= 2 and sum(done) >= 3  # the experts got through several subtasks
