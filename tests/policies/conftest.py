"""A tiny annotated, state-based LeRobot dataset shaped like Playtable (state 8, scene 24, action 7).

Built for real: ``LeRobotDataset.create`` (no videos) then helper A's
``write_annotated_dataset`` with ground-truth segments, which adds ``keyframe`` /
``skill_index`` / ``skill_confidence``, the subtask rows and ``meta/skills.json`` — the exact
files ``lerobot-train --policy.skill_source=annotations`` consumes.

Each skill moves the "hand" (first 3 state dims) in its own direction, so actions are a
function of the skill: a loss that uses the skill column can tell when it is wrong.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.data.skill_library import Skill, SkillLibrary

FPS = 15
STATE_DIM, ENV_DIM, ACTION_DIM = 8, 24, 7
SKILLS = (
    ("open_drawer", "open the drawer"),
    ("push_red_left", "push the red block to the left"),
    ("turn_on_led", "turn on the led"),
)
DIRECTIONS = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], dtype=np.float32)
# per episode: (skill, length) segments
EPISODES = (
    ((0, 12), (1, 10), (2, 11)),
    ((2, 10), (0, 12), (1, 9)),
    ((1, 11), (2, 10), (0, 10)),
    ((0, 9), (2, 12), (1, 12)),
)


def skill_library() -> SkillLibrary:
    return SkillLibrary(tuple(Skill(n, (text,)) for n, text in SKILLS))


def features() -> dict:
    return {
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": None},
        "observation.environment_state": {"dtype": "float32", "shape": (ENV_DIM,), "names": None},
        "action": {"dtype": "float32", "shape": (ACTION_DIM,), "names": None},
    }


def chain_text(segments) -> str:
    return ", then ".join(SKILLS[s][1] for s, _ in segments)


def write_raw_dataset(root: Path, repo_id: str, seed: int = 0):
    """The unannotated source: per episode one chain instruction as ``task``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(repo_id, FPS, features(), root=root, robot_type="playtable", use_videos=False)
    for segments in EPISODES:
        hand = rng.uniform(-0.1, 0.1, 3).astype(np.float32)
        scene = rng.normal(0, 1, ENV_DIM).astype(np.float32)
        task = chain_text(segments)
        for skill, length in segments:
            for _ in range(length):
                action = np.zeros(ACTION_DIM, dtype=np.float32)
                action[:3] = DIRECTIONS[skill] + rng.normal(0, 0.05, 3)
                action[6] = 1.0 if skill != 1 else -1.0
                state = np.zeros(STATE_DIM, dtype=np.float32)
                state[:3] = hand
                state[7] = action[6]
                ds.add_frame(
                    {
                        "observation.state": state,
                        "observation.environment_state": scene,
                        "action": action,
                        "task": task,
                    }
                )
                hand = hand + 0.02 * action[:3]
                scene = scene + rng.normal(0, 0.01, ENV_DIM).astype(np.float32)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset(repo_id, root=root, video_backend="pyav")


def annotations(relabel: int = 0) -> dict[int, EpisodeAnnotation]:
    """Ground-truth segments; ``relabel`` shifts every skill index (a different labelling of the same frames)."""
    out = {}
    for ep, segments in enumerate(EPISODES):
        segs, start = [], 0
        for skill, length in segments:
            segs.append((start, start + length - 1, (skill + relabel) % len(SKILLS)))
            start += length
        out[ep] = EpisodeAnnotation.from_segments(ep, start, segs)
    return out


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """The project's tests share 2 cores; one intra-op thread per test process avoids oversubscription."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def raw_dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("policy_data") / "raw"
    write_raw_dataset(root, "local/policy_raw")
    return root


@pytest.fixture(scope="session")
def annotated_dataset_root(raw_dataset_root) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kisa_lerobot.data.writer import write_annotated_dataset

    source = LeRobotDataset("local/policy_raw", root=raw_dataset_root, video_backend="pyav")
    out = raw_dataset_root.parent / "annotated"
    write_annotated_dataset(source, annotations(), skill_library(), out, repo_id="local/policy_annotated")
    return out


@pytest.fixture(scope="session")
def relabelled_dataset_root(raw_dataset_root) -> Path:
    """The same frames annotated differently (every skill index + 1): a second annotated dataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from kisa_lerobot.data.writer import write_annotated_dataset

    source = LeRobotDataset("local/policy_raw", root=raw_dataset_root, video_backend="pyav")
    out = raw_dataset_root.parent / "relabelled"
    write_annotated_dataset(
        source, annotations(relabel=1), skill_library(), out, repo_id="local/policy_relabelled"
    )
    return out
