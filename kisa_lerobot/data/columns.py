"""Names of the per-frame columns and metadata files that kisa-lerobot adds to a dataset.

Kept in one tiny module so that the writer, the ground-truth reader, the policies and the
annotator all agree on the spelling without importing each other.
"""

KEYFRAME = "keyframe"
"""bool per frame: True on the frame where a subtask is finished."""

SKILL_INDEX = "skill_index"
"""int64 per frame: index into the skill library, -1 = none / unknown."""

SKILL_CONFIDENCE = "skill_confidence"
"""float32 per frame: the annotator's confidence in ``skill_index`` (1.0 for ground truth)."""

SKILLS_META_FILE = "meta/skills.json"
"""Skill library + provenance, relative to the dataset root. LeRobot's ``info.json`` drops unknown
keys, so our metadata lives in its own file."""

UNKNOWN_SKILL = -1
"""Value of ``skill_index`` for frames whose skill is unknown."""

ANNOTATION_FEATURES: dict[str, dict] = {
    KEYFRAME: {"dtype": "bool", "shape": (1,), "names": None},
    SKILL_INDEX: {"dtype": "int64", "shape": (1,), "names": None},
    SKILL_CONFIDENCE: {"dtype": "float32", "shape": (1,), "names": None},
}
"""LeRobot feature specs of the three columns, as passed to ``dataset_tools.add_features``."""
