"""Publishing an annotated dataset on the Hugging Face Hub.

Uses LeRobot's own ``push_to_hub`` (repo creation, upload of the whole folder, generated dataset
card, ``v3.0`` tag) so the result is an ordinary LeRobot dataset. ``meta/skills.json`` lives in the
folder and is uploaded with it; the card additionally says, in words, that kisa-lerobot annotated
the dataset, with which skill library and by which annotator.
"""

from __future__ import annotations

import json
from pathlib import Path

from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX, SKILLS_META_FILE
from kisa_lerobot.data.dataset_io import open_dataset
from kisa_lerobot.data.ground_truth import read_skills_metadata
from kisa_lerobot.data.skill_library import SkillLibrary

DEFAULT_TAGS = ("kisa-lerobot", "skill-annotation", "keyframes")


def dataset_card_description(skills_doc: dict) -> str:
    """Markdown for the card's description: who annotated, with which library, how to read it."""
    library = SkillLibrary.from_dict(skills_doc)
    prov = skills_doc.get("provenance", {})
    lines = [
        "This dataset was annotated by **kisa-lerobot** (keyframe identification and skill annotation).",
        "",
        f"Per-frame columns: `{KEYFRAME}` (bool, the frame where a subtask is finished), `{SKILL_INDEX}` "
        f"(int64 index into the skill library, -1 = unknown) and `{SKILL_CONFIDENCE}` (float32). "
        "Subtasks are also written as LeRobot `language_persistent` rows of style `subtask`.",
        "",
        f"**Skill library** (`{SKILLS_META_FILE}`, version {library.version}, sha256 `{library.sha256()}`), "
        f"{len(library)} skills:",
        "",
    ]
    lines += [f"{i}. `{s.name}`: {s.text}" for i, s in enumerate(library.skills)]
    lines += [
        "",
        f"**Provenance**: annotator `{prov.get('annotator')}` version `{prov.get('annotator_version')}`, "
        f"checkpoint sha256 `{prov.get('checkpoint_sha256')}`.",
        "",
        "```json",
        json.dumps(prov, indent=2, sort_keys=True),
        "```",
    ]
    return "\n".join(lines)


def push_annotated_dataset(
    root: str | Path,
    repo_id: str,
    private: bool = False,
    tags: list[str] | None = None,
    branch: str | None = None,
) -> str:
    """Upload the annotated dataset at ``root`` as ``repo_id`` and return the repository URL.

    Refuses folders that are not kisa-lerobot annotated datasets (no ``meta/skills.json`` or missing
    columns), so an unannotated copy is never published under an annotation card.
    """
    from huggingface_hub import constants

    root = Path(root)
    skills_doc = read_skills_metadata(root)
    dataset = open_dataset(repo_id=repo_id, root=root)
    missing = [k for k in (KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE) if k not in dataset.meta.features]
    if missing:
        raise ValueError(
            f"{root} has {SKILLS_META_FILE} but lacks the columns {missing}; rewrite it with "
            "write_annotated_dataset before pushing."
        )
    all_tags = list(dict.fromkeys([*DEFAULT_TAGS, *(tags or [])]))
    dataset.push_to_hub(
        branch=branch,
        tags=all_tags,
        private=private,
        dataset_description=dataset_card_description(skills_doc),
    )
    return f"{constants.ENDPOINT}/datasets/{repo_id}"
