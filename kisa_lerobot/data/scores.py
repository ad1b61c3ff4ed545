"""The annotation as a LeRobot score: ``scores/kisa.parquet`` beside an annotated dataset.

LeRobot 0.7 stores named per-frame values next to a dataset (``lerobot.datasets.scores``), which
``lerobot-train --sample_weighting.*`` turns into per-sample loss weights. Its one weighting rule
(RA-BC) reads a *progress* signal and weights a sample by how much it grows over the policy's
action chunk, so besides the annotation's own columns the score carries ``kisa.cumulative_confidence``:
the running sum of the frame confidences (clipped at 0) within the episode. Its growth over a chunk
is the chunk's summed confidence, so RA-BC with a ``kappa`` of about the chunk size weights each
sample by how sure the annotator was of the frames it is trained to act on.

Written through LeRobot's ``score_dataset`` (so the signals carry descriptors, which RA-BC checks),
into the staged copy before it is renamed into place: the score appears with the dataset or not at
all. LeRobot 0.6 has no scores; there nothing is written.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX
from kisa_lerobot.data.skill_library import SkillLibrary
from kisa_lerobot.lerobot_compat import SCORES_AVAILABLE

SCORE_NAME = "kisa"
CONFIDENCE_SIGNAL = f"{SCORE_NAME}.{SKILL_CONFIDENCE}"
KEYFRAME_SIGNAL = f"{SCORE_NAME}.{KEYFRAME}"
SKILL_SIGNAL = f"{SCORE_NAME}.{SKILL_INDEX}"
PROGRESS_SIGNAL = f"{SCORE_NAME}.cumulative_confidence"


def cumulative_confidence(confidence: np.ndarray) -> np.ndarray:
    """The running sum of an episode's confidences, negative ones counted as 0 (never decreasing)."""
    return np.cumsum(np.clip(np.asarray(confidence, dtype=np.float64), 0.0, None)).astype(np.float32)


class AnnotationScorer:
    """A ``lerobot.rewards.scoring.FrameScorer`` over annotation columns already computed.

    ``columns`` holds the three annotation columns in global ``index`` order (the writer's arrays).
    """

    name = SCORE_NAME

    def __init__(self, columns: Mapping[str, np.ndarray], library: SkillLibrary, provenance: Mapping):
        self.columns = columns
        self.library = library
        self._provenance = dict(provenance)

    @property
    def provenance(self) -> Mapping[str, Any]:
        return self._provenance

    @property
    def descriptors(self) -> dict:
        from lerobot.rewards.scoring import SignalDescriptor

        return {
            CONFIDENCE_SIGNAL: SignalDescriptor(
                "the annotator's confidence in the frame's skill (the refiner's probability, or KISA's "
                "cosine similarity to the skill's text)",
                greater_is_better=True,
                bounds=(-1.0, 1.0),
            ),
            KEYFRAME_SIGNAL: SignalDescriptor(
                "true on the frame where a subtask finishes", greater_is_better=None, bounds=(0.0, 1.0)
            ),
            SKILL_SIGNAL: SignalDescriptor(
                "the frame's skill, a position in the library (meta/skills.json); -1: unknown",
                greater_is_better=None,
                labels=tuple(self.library.names),
            ),
            PROGRESS_SIGNAL: SignalDescriptor(
                "the running sum of the episode's confidences (negatives as 0): its growth over an "
                "action chunk is the chunk's summed confidence, the progress RA-BC weights by",
                greater_is_better=True,
                unit="confident frames",
            ),
        }

    def score_episode(self, dataset, episode_index: int):
        from lerobot.rewards.scoring import FrameSignals

        ep = dataset.meta.episodes[episode_index]
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        confidence = self.columns[SKILL_CONFIDENCE][lo:hi].astype(np.float32)
        return FrameSignals(
            frame_indices=np.arange(hi - lo, dtype=np.int64),
            signals={
                CONFIDENCE_SIGNAL: confidence,
                KEYFRAME_SIGNAL: self.columns[KEYFRAME][lo:hi].astype(bool),
                SKILL_SIGNAL: self.columns[SKILL_INDEX][lo:hi].astype(np.int64),
                PROGRESS_SIGNAL: cumulative_confidence(confidence),
            },
        )


def write_annotation_score(
    dataset, columns: Mapping[str, np.ndarray], library: SkillLibrary, provenance: Mapping
) -> bool:
    """Write ``scores/kisa.parquet`` for every episode of ``dataset`` (a LeRobotDataset being
    assembled); False, writing nothing, where the installed LeRobot has no scores."""
    if not SCORES_AVAILABLE:
        return False
    from lerobot.rewards.scoring import score_dataset

    score_dataset(dataset, AnnotationScorer(columns, library, provenance), overwrite=True)
    return True
