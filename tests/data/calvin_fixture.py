"""A tiny CALVIN split on disk, in CALVIN's layout and dtypes (dataset/README.md of mees/calvin).

Per frame ``episode_{id:07d}.npz`` with every key CALVIN stores: ``rgb_static`` uint8 [200, 200, 3],
``rgb_gripper`` uint8 [84, 84, 3], ``rgb_tactile`` uint8 [160, 120, 6], ``depth_static`` float32
[200, 200], ``depth_gripper`` float32 [84, 84], ``depth_tactile`` float32 [160, 120, 2],
``actions`` / ``rel_actions`` float32 [7], ``scene_obs`` float32 [24], ``robot_obs`` float64 [15]
(the README gives no dtype for it; the recorder stores float64). ``ep_start_end_ids.npy`` int64
[R, 2]; ``lang_annotations/auto_lang_ann.npy`` is ``np.save`` of CALVIN's pickled dict, with
``info.indx`` as a list of (start, end) tuples of numpy int64 (end inclusive), ``language.ann``,
``language.task`` and ``language.emb`` float32 [N, 1, 384]; ``scene_info.npy`` as in training/.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

RECORDINGS = [(0, 59), (100, 139)]
# (start, end inclusive, task, sentence); file order is deliberately not sorted by end
WINDOWS = [
    (18, 30, "turn_on_led", "press the button to turn on the led light"),
    (2, 15, "open_drawer", "pull the handle to open the drawer"),
    (25, 40, "move_slider_left", "push the sliding door to the left side"),
    (20, 30, "turn_on_led", "turn on the led"),  # same end frame as window 0: dropped
    (52, 59, "close_drawer", "push the drawer in"),  # 11 frames after the previous end: new run
    (100, 115, "lift_red_block_table", "pick up the red block from the table"),
    (118, 139, "stack_block", "stack the blocks on top of each other"),
]
# with max_gap=8, max_subtasks=2: (first, last, window indices) of the episodes the converter makes
EXPECTED_EPISODES = [(2, 30, [1, 0]), (31, 40, [2]), (52, 59, [4]), (100, 139, [5, 6])]
PLAN_FLAGS = {"max_gap": 8, "max_subtasks": 2}


def frame_arrays(frame_id: int) -> dict[str, np.ndarray]:
    """The arrays of frame ``frame_id`` (a deterministic function of the id)."""
    rng = np.random.default_rng(frame_id)
    static = np.zeros((200, 200, 3), dtype=np.uint8)
    static[:] = (40 + frame_id % 50 * 3, 90, 160 - frame_id % 40 * 2)
    x = 20 + (frame_id * 3) % 150
    static[80:120, x : x + 30] = (230, 60, 40)
    gripper = np.full((84, 84, 3), (frame_id * 2) % 200 + 20, dtype=np.uint8)
    return {
        "actions": rng.normal(size=7).astype(np.float32),
        "rel_actions": np.clip(rng.normal(size=7), -1, 1).astype(np.float32),
        "robot_obs": rng.normal(size=15).astype(np.float64),
        "scene_obs": rng.normal(size=24).astype(np.float32),
        "rgb_static": static,
        "rgb_gripper": gripper,
        "rgb_tactile": np.zeros((160, 120, 6), dtype=np.uint8),
        "depth_static": np.full((200, 200), 1.5, dtype=np.float32),
        "depth_gripper": np.full((84, 84), 0.3, dtype=np.float32),
        "depth_tactile": np.zeros((160, 120, 2), dtype=np.float32),
    }


def write_frame(split: Path, frame_id: int, arrays: dict[str, np.ndarray] | None = None) -> Path:
    path = split / f"episode_{frame_id:07d}.npz"
    np.savez(path, **(arrays if arrays is not None else frame_arrays(frame_id)))
    return path


def write_calvin_split(root: Path, split: str = "training") -> Path:
    """Write the fixture split at ``root/split``; returns ``root`` (the --calvin_dir)."""
    folder = root / split
    (folder / "lang_annotations").mkdir(parents=True, exist_ok=True)
    for first, last in RECORDINGS:
        for frame_id in range(first, last + 1):
            write_frame(folder, frame_id)
    np.save(folder / "ep_start_end_ids.npy", np.array(RECORDINGS, dtype=np.int64))
    np.save(folder / "scene_info.npy", {"calvin_scene_D": [RECORDINGS[0][0], RECORDINGS[-1][1]]})
    lang = {
        "language": {
            "ann": [w[3] for w in WINDOWS],
            "task": [w[2] for w in WINDOWS],
            "emb": np.zeros((len(WINDOWS), 1, 384), dtype=np.float32),
        },
        "info": {"episodes": [], "indx": [(np.int64(w[0]), np.int64(w[1])) for w in WINDOWS]},
    }
    np.save(folder / "lang_annotations" / "auto_lang_ann.npy", lang)
    return root
