"""Carry the per-frame ``skill_index`` annotation from a LeRobot dataset into a policy's ``forward``.

Why a lookup and not the raw column: LeRobot's ``batch_to_transition`` keeps only
``observation.*``, ``action``, ``*_is_pad`` and a fixed list of metadata keys, and a reloaded
(resumed) pipeline always uses that converter, so an extra dataset column never reaches the
processor steps. The global frame ``index`` does (it is one of the kept metadata keys). The
``SkillAnnotationLookupStep`` therefore holds the dataset's ``skill_index`` column as a tensor
indexed by ``index`` (saved with the preprocessor as safetensors, so resume works) and writes the
skill of every frame of the sample's history window into the complementary data, which
``transition_to_batch`` flattens into the batch as ``batch["skill_index"]`` ([B, T] int64).
At rollout there is no ``index`` and the step does nothing.

The step also writes a fingerprint of its table. A policy built from dataset metadata keeps the
table of the dataset it is trained on; when the fingerprints differ (fine-tuning a checkpoint,
whose reloaded preprocessor holds the old dataset's table, on a new annotated dataset) it looks the
skills up again in its own table, so a stale table is never silently used.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import torch
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry

from kisa_lerobot.cli import UserError
from kisa_lerobot.data.columns import SKILL_INDEX, SKILLS_META_FILE, UNKNOWN_SKILL
from kisa_lerobot.data.skill_library import SkillLibrary

FINGERPRINT_KEY = "skill_table_fingerprint"
"""Batch key (a str) with the fingerprint of the table that produced ``batch[SKILL_INDEX]``."""


STALE_TABLE = "stale"
"""Fingerprint written when the frame index lies outside the step's table (built for another dataset)."""
SKILL_SEGMENT = "skill_segment"
"""Batch key: [B, T] which skill segment of its episode each window frame is in (0 = the first run of
one skill), what ``--policy.subtask_instruction_prob`` pairs with the instruction's clauses."""
SKILL_SEGMENTS = "skill_segments"
"""Batch key: [B] the number of skill segments in the current frame's episode."""
SKILL_FRAMES_LEFT = "skill_frames_left"
"""Batch key: [B] frames from the current frame to the last of its run of one skill (0 on the
keyframe, where the subtask is finished), what ``--policy.completion_weight`` reads."""


class AnnotationColumnsMissingError(UserError, ValueError):
    """The dataset lacks the annotation columns or skill library that a policy mode needs."""


def _missing_message(what: str, dataset_meta) -> str:
    return (
        f"{what} in dataset {getattr(dataset_meta, 'repo_id', '?')!r} (root {getattr(dataset_meta, 'root', '?')}). "
        f"--policy.skill_source=annotations trains on the per-frame {SKILL_INDEX!r} column and the skill "
        f"library {SKILLS_META_FILE}. Produce an annotated copy of the dataset first with `kisa-annotate` "
        "(KISA, kisa_lerobot/commands/annotate.py) or with the ground-truth writer "
        "kisa_lerobot.data.writer.write_annotated_dataset, and train on that copy; or use "
        "--policy.skill_source=vq for unsupervised skill discovery."
    )


def require_annotated(dataset_meta) -> SkillLibrary:
    """The dataset's skill library; a clear error when the column or ``meta/skills.json`` is missing."""
    if SKILL_INDEX not in dataset_meta.features:
        raise AnnotationColumnsMissingError(_missing_message(f"No {SKILL_INDEX!r} column", dataset_meta))
    path = Path(dataset_meta.root) / SKILLS_META_FILE
    if not path.is_file():
        raise AnnotationColumnsMissingError(
            _missing_message(f"No skill library file {SKILLS_META_FILE}", dataset_meta)
        )
    return SkillLibrary.load(path)


def load_skill_table(dataset_meta) -> tuple[torch.Tensor, torch.Tensor]:
    """Per global frame index: the skill (int64, -1 unknown) and the index of its episode's first frame."""
    files = sorted((Path(dataset_meta.root) / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(
            f"No parquet files under {Path(dataset_meta.root) / 'data'}; is this a LeRobot v3 dataset?"
        )
    index, episode, skill = [], [], []
    for f in files:
        t = pq.read_table(f, columns=["index", "episode_index", SKILL_INDEX])
        index.append(t.column("index").to_numpy())
        episode.append(t.column("episode_index").to_numpy())
        skill.append(np.asarray(t.column(SKILL_INDEX).to_pylist(), dtype=np.int64).reshape(-1))
    index, episode, skill = np.concatenate(index), np.concatenate(episode), np.concatenate(skill)
    n = int(index.max()) + 1
    skills = np.full(n, UNKNOWN_SKILL, dtype=np.int64)
    skills[index] = skill
    first = {}
    for e in np.unique(episode):
        first[int(e)] = int(index[episode == e].min())
    episode_from = np.zeros(n, dtype=np.int64)
    episode_from[index] = [first[int(e)] for e in episode]
    return torch.from_numpy(skills), torch.from_numpy(episode_from)


def run_index(skills: torch.Tensor, episode_from: torch.Tensor) -> torch.Tensor:
    """Per global frame: which run of equal skills it is in, counted over the whole table; a run
    never crosses an episode's start, so both tables below read their runs from this one count."""
    n = int(skills.shape[0])
    new_run = torch.ones(n, dtype=torch.bool)
    new_run[1:] = (skills[1:] != skills[:-1]) | (episode_from[1:] == torch.arange(n)[1:])
    return torch.cumsum(new_run.long(), 0) - 1


def segment_table(skills: torch.Tensor, episode_from: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per global frame: the run of equal skills it is in, counted from its episode's start, and the
    number of runs in its episode."""
    run = run_index(skills, episode_from)
    segment = run - run[episode_from]
    count = torch.zeros(int(skills.shape[0]), dtype=torch.long)
    count.scatter_reduce_(0, episode_from, segment, reduce="amax")
    return segment, count[episode_from] + 1


def frames_to_run_end(skills: torch.Tensor, episode_from: torch.Tensor) -> torch.Tensor:
    """Per global frame: how many frames after it its run of equal skills (within its episode) goes on."""
    run = run_index(skills, episode_from)
    frame = torch.arange(int(skills.shape[0]))
    last = torch.zeros(int(run[-1]) + 1 if len(run) else 0, dtype=torch.long)
    last.scatter_reduce_(0, run, frame, reduce="amax", include_self=False)
    return last[run] - frame


def table_fingerprint(skills: torch.Tensor, episode_from: torch.Tensor) -> str:
    h = hashlib.sha256()
    h.update(skills.numpy().astype("<i8").tobytes())
    h.update(episode_from.numpy().astype("<i8").tobytes())
    return h.hexdigest()[:16]


def lookup_window(
    skills: torch.Tensor, episode_from: torch.Tensor, index, offsets: list[int]
) -> torch.Tensor:
    """Skills [B, len(offsets)] of frames ``index + offsets``, clamped to each frame's episode start
    (those positions are padding in the sample anyway)."""
    idx = torch.as_tensor(index).long().cpu().reshape(-1)
    if idx.numel() and (idx.min() < 0 or idx.max() >= skills.shape[0]):
        raise IndexError(
            f"Frame index {int(idx.max())} is outside the skill table ({skills.shape[0]} frames): the table "
            "was built for another dataset."
        )
    off = torch.tensor(list(offsets), dtype=torch.long)
    frames = torch.maximum(idx[:, None] + off[None, :], episode_from[idx][:, None])
    return skills[frames]


@ProcessorStepRegistry.register(name="kisa_skill_annotation_lookup")
@dataclass
class SkillAnnotationLookupStep(ProcessorStep):
    """Writes ``skill_index`` [B, T] for frames ``index + offsets`` (clamped to the episode start)."""

    offsets: list[int] = field(default_factory=lambda: [0])
    num_frames: int = 0

    def __post_init__(self) -> None:
        self._skills = torch.full((self.num_frames,), UNKNOWN_SKILL, dtype=torch.long)
        self._episode_from = torch.zeros(self.num_frames, dtype=torch.long)
        self._fingerprint = table_fingerprint(self._skills, self._episode_from)
        self._segment, self._segments = segment_table(self._skills, self._episode_from)
        self._frames_left = frames_to_run_end(self._skills, self._episode_from)

    @classmethod
    def from_dataset(cls, dataset_meta, offsets: list[int]) -> SkillAnnotationLookupStep:
        skills, episode_from = load_skill_table(dataset_meta)
        step = cls(offsets=list(offsets), num_frames=int(skills.shape[0]))
        step.load_state_dict({"skill_index": skills, "episode_from": episode_from})
        return step

    @property
    def fingerprint(self) -> str:
        return self._fingerprint

    def __call__(self, transition):
        comp = transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}
        if "index" not in comp or self.num_frames == 0:
            return transition
        new_comp = dict(comp)
        try:
            new_comp[SKILL_INDEX] = lookup_window(
                self._skills, self._episode_from, comp["index"], self.offsets
            )
            new_comp[SKILL_SEGMENT] = lookup_window(
                self._segment, self._episode_from, comp["index"], self.offsets
            )
            current = torch.as_tensor(comp["index"]).long().cpu().reshape(-1)
            new_comp[SKILL_SEGMENTS] = self._segments[current]
            new_comp[SKILL_FRAMES_LEFT] = self._frames_left[current]
            new_comp[FINGERPRINT_KEY] = self._fingerprint
        except IndexError:  # a table from another (smaller) dataset: the policy's own table must answer
            new_comp[FINGERPRINT_KEY] = STALE_TABLE
        new = dict(transition)
        new[TransitionKey.COMPLEMENTARY_DATA] = new_comp
        return new

    def get_config(self) -> dict[str, Any]:
        return {"offsets": list(self.offsets), "num_frames": int(self.num_frames)}

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"skill_index": self._skills.clone(), "episode_from": self._episode_from.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self._skills = state["skill_index"].long().cpu().clone()
        self._episode_from = state["episode_from"].long().cpu().clone()
        self.num_frames = int(self._skills.shape[0])
        self._fingerprint = table_fingerprint(self._skills, self._episode_from)
        self._segment, self._segments = segment_table(self._skills, self._episode_from)
        self._frames_left = frames_to_run_end(self._skills, self._episode_from)

    def transform_features(self, features):
        return features
