"""The policies' training data: state-only copies of the Playtable demos, annotated three ways.

Why state-only: the policies read ``observation.state`` / ``observation.environment_state``
(paper's state-based setting), but LeRobot decodes every camera frame of every sample's history
window (``observation_delta_indices`` apply to all ``observation.*`` keys), which would make
CPU training decode-bound. The cameras are needed only to *annotate*, so annotators read the
video dataset and their annotations are written onto the state-only copy (same episodes, same
frames).

Why no ``language_persistent`` rows: the policies read the ``skill_index`` column, while LeRobot
decodes the per-frame list of language rows with every sample, which nearly doubles the cost of
reading a frame (docs/results.md).

Variants (all the same frames and actions; only the skill columns differ):
- ``ground_truth``: the demos' oracle columns (the upper bound, LISA+GT); also what LCBC and
  LISA (vq) train on, since they ignore the columns.
- ``kisa`` / ``weak``: the columns replaced by an annotator's ``EpisodeAnnotation``s.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path

from kisa_lerobot.data.annotation import EpisodeAnnotation

COPIED_META_FILES = ("meta/skills.json", "meta/playtable_episodes.json")


def camera_features(meta) -> list[str]:
    return [k for k, ft in meta.features.items() if ft.get("dtype") in ("video", "image")]


def state_only_copy(source_root: str | Path, output_dir: str | Path, repo_id: str) -> Path:
    """A copy of the dataset at ``source_root`` without its camera features and language rows
    (atomic: written beside, then renamed). Our own meta files (skill library, episode summaries)
    are copied too, since LeRobot's dataset_tools do not carry custom meta files."""
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    from kisa_lerobot.data import open_dataset

    source_root, output_dir = Path(source_root), Path(output_dir)
    source = open_dataset(None, root=source_root)
    dropped = camera_features(source.meta)
    if LANGUAGE_PERSISTENT in source.meta.features:
        dropped.append(LANGUAGE_PERSISTENT)
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.tmp-", dir=output_dir.parent))
    try:
        staged = tmp / "dataset"
        if dropped:
            modify_features(source, remove_features=dropped, output_dir=staged, repo_id=repo_id)
        else:
            shutil.copytree(source_root, staged)
        for name in COPIED_META_FILES:
            if (source_root / name).is_file():
                shutil.copy2(source_root / name, staged / name)
        if output_dir.exists():
            shutil.rmtree(output_dir)
        os.replace(staged, output_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return output_dir


def write_variant(
    state_root: str | Path,
    annotations: Mapping[int, EpisodeAnnotation],
    library,
    output_dir: str | Path,
    repo_id: str,
    annotator: str,
    parameters: dict | None = None,
) -> Path:
    """The state-only dataset with its skill columns replaced by ``annotations`` (one per episode)."""
    from kisa_lerobot.data import open_dataset, write_annotated_dataset
    from kisa_lerobot.data.writer import default_provenance

    state_root = Path(state_root)
    source = open_dataset(None, root=state_root)
    out = write_annotated_dataset(
        source,
        dict(annotations),
        library,
        Path(output_dir),
        repo_id=repo_id,
        provenance=default_provenance(annotator=annotator, parameters=parameters or {}),
        overwrite=True,
        language_rows=False,
    )
    episodes_meta = state_root / COPIED_META_FILES[1]
    if episodes_meta.is_file():
        shutil.copy2(episodes_meta, Path(out) / COPIED_META_FILES[1])
    return Path(out)
