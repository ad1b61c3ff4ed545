"""LISA's text head (LeRobot 0.6 ``PreTrainedPolicy.supports_text_generation`` / ``generate_text``, what
``lerobot-rollout --interactive`` shows and queries): the active skill as text, and the next subtask
the high level chooses for a goal, without changing what the next action depends on."""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import INSTRUCTIONS, chain_batch, chain_policy, features_config, train_toy, window

from kisa_lerobot.lerobot_compat import ROLLOUT_DRIVES_SIM_ENVS


def _obs(flag: float, task: str) -> dict:
    state = torch.zeros(1, 8)
    state[0, 0] = flag  # the toy's "first subtask done" flag: +1 before, -1 after
    return {"observation.state": state, "observation.environment_state": torch.zeros(1, 24), "task": [task]}


def test_generate_text_reports_the_active_skill_and_the_next_subtask():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    policy = chain_policy()
    policy.config.skill_texts = list(INSTRUCTIONS)
    train_toy(policy, lambda: chain_batch(32, window(policy), g)[0], steps=80)
    policy.eval()
    assert policy.supports_text_generation()
    goal = f"{INSTRUCTIONS[2]}, then {INSTRUCTIONS[3]}"

    assert policy.generate_text(_obs(1.0, goal)) == INSTRUCTIONS[2]  # before any action: what it would choose
    assert policy.history.states is None  # ... without starting a history
    for _ in range(2):
        policy.select_action(_obs(1.0, goal))
    states, steps, current = (
        policy.history.states.clone(),
        policy.history.steps.clone(),
        policy.current_skills,
    )
    assert policy.generate_text(_obs(1.0, goal)) == policy.skill_text(int(current[0])) == INSTRUCTIONS[2]

    # lerobot-rollout's autosteer: the next subtask for the goal, once the first is done
    query = {**_obs(-1.0, goal), "query_kind": "next_subtask", "query_text": goal}
    assert policy.generate_text(query) == INSTRUCTIONS[3]
    assert torch.equal(policy.history.states, states) and torch.equal(policy.history.steps, steps)
    assert torch.equal(policy.current_skills, current)


def test_vq_reports_its_code_and_refuses_next_subtask():
    cfg = features_config(LISAConfig(device="cpu", context_length=3, horizon=2))
    policy = LISAPolicy(cfg).eval()
    policy.select_action(_obs(1.0, INSTRUCTIONS[0]))
    assert policy.generate_text(_obs(1.0, INSTRUCTIONS[0])).startswith("skill code ")
    query = {**_obs(1.0, INSTRUCTIONS[0]), "query_kind": "next_subtask", "query_text": INSTRUCTIONS[0]}
    with pytest.raises(ValueError, match="skill_source=vq"):
        policy.generate_text(query)


class _Console:
    """A line-by-line reader of a child process's output, to wait for what it announces."""

    def __init__(self, proc: subprocess.Popen):
        self.proc, self.lines, self.seen = proc, queue.Queue(), []
        threading.Thread(target=lambda: [self.lines.put(x) for x in proc.stdout], daemon=True).start()

    def wait_for(self, text: str, timeout: float = 180.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=1.0)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if text in line:
                return line
        raise AssertionError(f"{text!r} never appeared; the console said:\n{''.join(self.seen)[-4000:]}")

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()


@pytest.mark.skipif(not ROLLOUT_DRIVES_SIM_ENVS, reason="LeRobot 0.6's lerobot-rollout drives robots only")
def test_lerobot_rollout_autosteers_playtable_with_lisas_next_subtask(tmp_path):
    """A real ``lerobot-rollout`` on Playtable as a sim robot, LISA as its own planner: ``/autosteer``
    asks LISA's ``generate_text`` for the ``next_subtask`` of the goal, and the reply (a library text)
    becomes the low level's task. LeRobot's sim robot feeds the robot state only, so the LISA here
    reads ``observation.state`` alone (untrained: which skill it picks is not the point)."""
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_pre_post_processors

    from kisa_lerobot.sim.playtable.tasks import TASKS

    names = ["open_drawer", "close_drawer", "turn_on_led", "turn_off_led"]
    texts = [TASKS[n].instructions[0] for n in names]
    cfg = LISAConfig(
        device="cpu", skill_source="annotations", num_skills=4, skill_names=names, skill_texts=texts
    )
    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (8,))}
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    torch.manual_seed(0)
    ckpt = tmp_path / "lisa"
    LISAPolicy(cfg).save_pretrained(ckpt)
    for processor in make_pre_post_processors(cfg, dataset_stats=None):
        processor.save_pretrained(ckpt)

    cmd = [
        str(Path(sys.executable).parent / "lerobot-rollout"),
        "--strategy.type=base",
        "--interactive=true",
        "--robot.type=sim",
        "--robot.env.type=playtable",
        "--robot.env.static_size=32",
        "--robot.env.gripper_camera=false",
        f"--policy.path={ckpt}",
        "--device=cpu",
        "--fps=15",
        "--duration=120",
        f"--task={texts[0]}",
        "--autosteer_interval_s=0.2",
        "--play_sounds=false",
        "--return_to_initial_position=false",
    ]
    env = {**os.environ, "MUJOCO_GL": "egl", "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    console = _Console(proc)
    try:
        console.wait_for("Interactive rollout session")
        console.send("/start")
        console.wait_for("Rollout running")
        console.send(f"/autosteer {texts[0]}, then {texts[2]}")
        picked = [console.wait_for("Autosteer subtask: ") for _ in range(2)]
        console.send("/stop")
        assert proc.wait(timeout=120) == 0, "".join(console.seen)[-4000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    for line in picked:
        assert line.split("Autosteer subtask: ", 1)[1].split("'")[1] in texts
    console.wait_for("Rollout finished")
