"""The dataset layer: read LeRobot v3 datasets, the annotation schema and skill library, write and
read annotated copies, push them to the hub, and a synthetic dataset for tests.

Importing this package is cheap: LeRobot (slow to import) is only loaded when a function needs it.
"""

from kisa_lerobot.data.annotation import AnnotationError, EpisodeAnnotation, Segment
from kisa_lerobot.data.columns import (
    KEYFRAME,
    SKILL_CONFIDENCE,
    SKILL_INDEX,
    SKILLS_META_FILE,
    UNKNOWN_SKILL,
)
from kisa_lerobot.data.dataset_io import (
    CameraKeyError,
    DatasetNotFoundError,
    EpisodeData,
    camera_keys,
    iter_episodes,
    open_dataset,
)
from kisa_lerobot.data.ground_truth import (
    NoAnnotationsError,
    read_annotations,
    read_skill_library,
    read_skills_metadata,
)
from kisa_lerobot.data.hub import push_annotated_dataset
from kisa_lerobot.data.skill_library import Skill, SkillLibrary, SkillLibraryError
from kisa_lerobot.data.synthetic import make_synthetic_dataset, synthetic_skill_library
from kisa_lerobot.data.writer import (
    AnnotationMismatchError,
    default_provenance,
    subtask_rows,
    write_annotated_dataset,
)

__all__ = [
    "KEYFRAME",
    "SKILLS_META_FILE",
    "SKILL_CONFIDENCE",
    "SKILL_INDEX",
    "UNKNOWN_SKILL",
    "AnnotationError",
    "AnnotationMismatchError",
    "CameraKeyError",
    "DatasetNotFoundError",
    "EpisodeAnnotation",
    "EpisodeData",
    "NoAnnotationsError",
    "Segment",
    "Skill",
    "SkillLibrary",
    "SkillLibraryError",
    "camera_keys",
    "default_provenance",
    "iter_episodes",
    "make_synthetic_dataset",
    "open_dataset",
    "push_annotated_dataset",
    "read_annotations",
    "read_skill_library",
    "read_skills_metadata",
    "subtask_rows",
    "synthetic_skill_library",
    "write_annotated_dataset",
]
