"""A tiny, real LeRobot v3 dataset with known subtask segments, for tests and the quickstart.

Every segment shows one skill: a square in the skill's colour, on a background tinted with the same
colour, moves from a start point to the skill's target corner. Skills therefore look different
from each other (so a frozen image encoder can tell them apart) and progress visibly within a
segment (so "finished" is visible). State = square position + target, action = the per-frame
displacement. The episode's ``task`` is the chain instruction ("a, then b, then c"), unlabelled per
frame like a Playtable / CALVIN long-horizon demo. The ground-truth annotations it was built from
are returned alongside, so writers, readers and annotators can be checked against them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment
from kisa_lerobot.data.skill_library import Skill, SkillLibrary

# name, instruction, RGB colour, target corner (x, y in [0, 1])
_SKILLS: tuple[tuple[str, str, tuple[int, int, int], tuple[float, float]], ...] = (
    ("move_red", "move the red square to the top left", (220, 40, 40), (0.15, 0.15)),
    ("move_green", "move the green square to the top right", (40, 200, 60), (0.85, 0.15)),
    ("move_blue", "move the blue square to the bottom right", (40, 70, 230), (0.85, 0.85)),
    ("move_yellow", "move the yellow square to the bottom left", (230, 210, 40), (0.15, 0.85)),
    ("move_magenta", "move the magenta square to the centre", (210, 50, 200), (0.5, 0.5)),
    ("move_cyan", "move the cyan square to the top centre", (40, 200, 210), (0.5, 0.15)),
)

STATE_NAMES = ("square_x", "square_y", "target_x", "target_y")
ACTION_NAMES = ("dx", "dy")


def synthetic_skill_library(num_skills: int = 4) -> SkillLibrary:
    """The first ``num_skills`` synthetic skills (at most 6)."""
    if not 1 <= num_skills <= len(_SKILLS):
        raise ValueError(f"num_skills must be in 1..{len(_SKILLS)}, got {num_skills}.")
    return SkillLibrary(tuple(Skill(n, (text,)) for n, text, _, _ in _SKILLS[:num_skills]))


def chain_instruction(library: SkillLibrary, skills: Sequence[int]) -> str:
    """The unlabelled long-horizon instruction of an episode: "a, then b, then c"."""
    return ", then ".join(library.texts[s] for s in skills)


def _render(size: tuple[int, int], skill: int, pos: np.ndarray, progress: float) -> np.ndarray:
    """One frame: tinted background, grey target marker, the coloured square at ``pos``."""
    h, w = size
    colour = np.array(_SKILLS[skill][2], dtype=np.float32)
    img = np.empty((h, w, 3), dtype=np.float32)
    img[...] = 0.75 * 235.0 + 0.25 * colour
    # a faint horizontal gradient that depends on progress, so consecutive frames differ everywhere
    img *= (0.9 + 0.1 * progress * np.linspace(0.0, 1.0, w, dtype=np.float32))[None, :, None]
    half = max(2, min(h, w) // 8)
    tx, ty = _SKILLS[skill][3]
    cy, cx = int(round(ty * (h - 1))), int(round(tx * (w - 1)))
    img[max(0, cy - half - 1) : cy + half + 2, max(0, cx - half - 1) : cx + half + 2] = 90.0
    y, x = int(round(pos[1] * (h - 1))), int(round(pos[0] * (w - 1)))
    img[max(0, y - half) : y + half + 1, max(0, x - half) : x + half + 1] = colour
    return np.clip(img, 0, 255).astype(np.uint8)


def _random_segment_lengths(rng: np.random.Generator, num_episodes: int) -> list[tuple[int, ...]]:
    return [tuple(int(v) for v in rng.integers(6, 13, size=3)) for _ in range(num_episodes)]


def make_synthetic_dataset(
    root: str | Path,
    repo_id: str = "local/synthetic",
    num_episodes: int = 3,
    segment_lengths: Sequence[Sequence[int]] | None = ((8, 10, 7), (9, 7, 8), (7, 9, 10)),
    fps: int = 10,
    image_size: tuple[int, int] = (48, 64),
    camera_keys: Sequence[str] = ("observation.images.top",),
    use_videos: bool = True,
    seed: int = 0,
    num_skills: int = 4,
    segment_skills: Sequence[Sequence[int]] | None = None,
):
    """Write a synthetic LeRobot v3 dataset under ``root`` (must not exist) and return
    ``(dataset, ground_truth_annotations, skill_library)``.

    ``segment_lengths``: one tuple of segment lengths per episode; ``None`` draws 3 segments of 6-12
    frames per episode from ``seed``. If the given tuple list is longer than ``num_episodes`` only the
    first ``num_episodes`` are used. ``segment_skills``: per episode, one skill index per segment;
    ``None`` draws skills from ``seed`` with no skill repeated within an episode.
    ``image_size`` is (height, width). With ``use_videos=False`` images are lossless PNGs in parquet.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} already exists; pass a new directory for the synthetic dataset.")
    rng = np.random.default_rng(seed)
    library = synthetic_skill_library(num_skills)

    if segment_lengths is None:
        lengths = _random_segment_lengths(rng, num_episodes)
    else:
        lengths = [tuple(int(v) for v in ep) for ep in segment_lengths]
        if len(lengths) < num_episodes:
            raise ValueError(
                f"segment_lengths has {len(lengths)} episodes but num_episodes={num_episodes}; "
                "give one tuple per episode or pass segment_lengths=None for random lengths."
            )
        lengths = lengths[:num_episodes]
    if any(v < 1 for ep in lengths for v in ep) or any(len(ep) == 0 for ep in lengths):
        raise ValueError(f"Every episode needs at least one segment of at least one frame, got {lengths}.")

    if segment_skills is None:
        skills_per_ep = []
        for ep in lengths:
            if len(ep) <= num_skills:
                skills_per_ep.append(rng.permutation(num_skills)[: len(ep)].tolist())
            else:
                skills_per_ep.append(rng.integers(0, num_skills, size=len(ep)).tolist())
    else:
        skills_per_ep = [list(map(int, s)) for s in segment_skills][:num_episodes]
        if len(skills_per_ep) < num_episodes or any(
            len(s) != len(ep) for s, ep in zip(skills_per_ep, lengths, strict=False)
        ):
            raise ValueError("segment_skills must give one skill per segment for every episode.")
        if any(not 0 <= s < num_skills for ep in skills_per_ep for s in ep):
            raise ValueError(f"segment_skills must be in 0..{num_skills - 1}.")

    h, w = image_size
    img_dtype = "video" if use_videos else "image"
    features = {
        key: {"dtype": img_dtype, "shape": (h, w, 3), "names": ["height", "width", "channels"]}
        for key in camera_keys
    }
    features["observation.state"] = {"dtype": "float32", "shape": (4,), "names": list(STATE_NAMES)}
    features["action"] = {"dtype": "float32", "shape": (2,), "names": list(ACTION_NAMES)}

    dataset = LeRobotDataset.create(
        repo_id=repo_id,
        fps=fps,
        features=features,
        root=root,
        robot_type="synthetic_square",
        use_videos=use_videos,
        video_backend="pyav",
    )
    annotations: dict[int, EpisodeAnnotation] = {}
    for ep_idx in tqdm(range(num_episodes), desc="Synthetic episodes", leave=False):
        seg_lens, seg_skills = lengths[ep_idx], skills_per_ep[ep_idx]
        task = chain_instruction(library, seg_skills)
        segments, start = [], 0
        pos = rng.uniform(0.3, 0.7, size=2)
        for seg_len, skill in zip(seg_lens, seg_skills, strict=True):
            target = np.array(_SKILLS[skill][3])
            begin = pos.copy()
            for i in range(seg_len):
                progress = (i + 1) / seg_len
                new_pos = begin + (target - begin) * progress
                frame = {
                    "observation.state": np.concatenate([pos, target]).astype(np.float32),
                    "action": (new_pos - pos).astype(np.float32),
                    "task": task,
                }
                image = _render((h, w), skill, pos, progress)
                for c, key in enumerate(camera_keys):
                    # other cameras see the same scene mirrored, so they are distinct but consistent
                    frame[key] = image if c == 0 else np.ascontiguousarray(image[:, ::-1])
                dataset.add_frame(frame)
                pos = new_pos
            segments.append(Segment(start, start + seg_len - 1, skill))
            start += seg_len
            # the next subtask starts from a fresh random position
            pos = rng.uniform(0.3, 0.7, size=2)
        dataset.save_episode()
        annotations[ep_idx] = EpisodeAnnotation.from_segments(ep_idx, start, segments)
    dataset.finalize()
    reopened = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    return reopened, annotations, library
