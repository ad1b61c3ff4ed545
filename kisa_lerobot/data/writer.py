"""Writing an annotated copy of a LeRobot dataset.

The output is a *new* dataset: the source plus

- per-frame columns ``keyframe`` (bool), ``skill_index`` (int64, -1 = unknown) and
  ``skill_confidence`` (float32), their stats added to ``meta/stats.json``;
- ``meta/skills.json``: the skill library and the provenance of the annotation;
- ``scores/kisa.parquet`` (LeRobot >= 0.7): the same columns as a LeRobot score, for
  ``lerobot-train --sample_weighting.*`` (``kisa_lerobot.data.scores``);
- LeRobot-native ``language_persistent`` rows of style ``"subtask"``, one per segment, so LeRobot's
  own ``language_render.active_at(t, persistent=rows, style="subtask")`` gives the current subtask.
  ``content`` is the skill's text (``SkillLibrary.texts``), ``timestamp`` is the stored (float32)
  timestamp of the segment's first frame. Segments of unknown skill (-1) get a row whose
  ``content`` is ``None``: the previous subtask is over, the current one is unknown (LeRobot's
  renderer turns ``None`` into ``""``). Writing a row for every segment also lets the ground-truth
  reader recover the segment boundaries exactly, even between two segments of the same skill.
  Rows of other styles already in the source (plan, memory, task_aug, ... e.g. from LeRobot's
  ``lerobot-annotate``) and its ``language_events`` column are kept as they are; its subtask rows are
  replaced (``keep_subtasks=True`` keeps them and writes none of ours: ``active_at`` reads one subtask
  timeline per episode, so two annotators' subtask rows cannot share the column; our segments are
  then read back from the keyframe / skill columns alone, one segment per keyframe).

The source is never modified. The copy is assembled in a temporary folder next to ``output_dir``
and renamed into place, so a reader never sees a half-written dataset and a failure leaves nothing
behind.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from kisa_lerobot.cli import ConfigError, OutputExistsError, UserError
from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.data.backend_probe import quiet_backend_probe
from kisa_lerobot.data.columns import (
    ANNOTATION_FEATURES,
    KEYFRAME,
    SKILL_CONFIDENCE,
    SKILL_INDEX,
    SKILLS_META_FILE,
    UNKNOWN_SKILL,
)
from kisa_lerobot.data.scores import write_annotation_score
from kisa_lerobot.data.skill_library import SkillLibrary

SUBTASK_STYLE = "subtask"
SUBTASK_ROLE = "assistant"


class AnnotationMismatchError(UserError, ValueError):
    """The annotations do not fit the source dataset (missing episode, wrong length, bad skill)."""


def kisa_version() -> str:
    try:
        return version("kisa-lerobot")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def default_provenance(**overrides: Any) -> dict[str, Any]:
    """Provenance with every documented key present; annotators pass what they know."""
    prov: dict[str, Any] = {
        "annotator": "unspecified",
        "annotator_version": kisa_version(),
        "checkpoint_sha256": None,
        "parameters": {},
    }
    prov.update(overrides)
    return prov


def subtask_rows(
    annotation: EpisodeAnnotation, library: SkillLibrary, timestamps: np.ndarray
) -> list[dict[str, Any]]:
    """The episode's ``language_persistent`` subtask rows, sorted by time: one row per segment,
    stamped with the stored float32 timestamp of the segment's first frame."""
    rows = []
    for seg in annotation.segments:
        content = None if seg.skill == UNKNOWN_SKILL else library.texts[seg.skill]
        rows.append(
            {
                "role": SUBTASK_ROLE,
                "content": content,
                "style": SUBTASK_STYLE,
                "timestamp": float(np.float32(timestamps[seg.start])),
                "camera": None,
                "tool_calls": None,
            }
        )
    return rows


def _check_annotations(
    source, annotations: Mapping[int, EpisodeAnnotation], library: SkillLibrary, partial: bool = False
) -> None:
    meta = source.meta
    expected = set(range(meta.total_episodes))
    given = {int(k) for k in annotations}
    missing = sorted(expected - given)
    if partial and not given:
        raise AnnotationMismatchError("No annotation given; annotate at least one episode.")
    if missing and not partial:
        raise AnnotationMismatchError(
            f"No annotation for episode(s) {missing[:20]} of {source.repo_id}; every episode of the source "
            "must be annotated (annotate the whole dataset, or drop those episodes first with "
            "lerobot.datasets.dataset_tools.delete_episodes)."
        )
    extra = sorted(given - expected)
    if extra:
        raise AnnotationMismatchError(
            f"Annotations given for episode(s) {extra[:20]}, which {source.repo_id} does not have "
            f"(it has episodes 0..{meta.total_episodes - 1})."
        )
    for key, ann in annotations.items():
        if not isinstance(ann, EpisodeAnnotation):
            raise AnnotationMismatchError(
                f"Annotation of episode {key} is a {type(ann).__name__}, not an EpisodeAnnotation."
            )
        if ann.episode_index != int(key):
            raise AnnotationMismatchError(
                f"The annotation stored under episode {key} says it is for episode {ann.episode_index}."
            )
        length = int(meta.episodes[int(key)]["length"])
        if ann.length != length:
            raise AnnotationMismatchError(
                f"Episode {key} has {length} frames but its annotation has length {ann.length}; "
                "annotate the episode as stored in this dataset."
            )
        if ann.length and int(ann.skill_index.max()) >= len(library):
            raise AnnotationMismatchError(
                f"Episode {key} uses skill index {int(ann.skill_index.max())}, but the skill library has only "
                f"{len(library)} skills {list(library.names)}; use the library the annotator was built with."
            )


def _check_output(source, output_dir: Path, overwrite: bool) -> None:
    src_root = Path(source.root).resolve()
    if output_dir == src_root or output_dir in src_root.parents or src_root in output_dir.parents:
        raise ConfigError(
            f"output_dir {output_dir} overlaps the source dataset at {src_root}; the source is never "
            "modified, so write the annotated copy to a separate folder."
        )
    if output_dir.exists() and not overwrite:
        raise OutputExistsError(
            f"{output_dir} already exists; choose another output_dir or pass overwrite=True to replace it."
        )


def _read_source_language(source) -> dict[int, list[dict]]:
    """Per episode, the source's existing ``language_persistent`` rows (empty when it has none), as
    plain Python values (pyarrow, not pandas: nested ``tool_calls`` stay lists, not numpy arrays)."""
    import pyarrow.parquet as pq
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    if LANGUAGE_PERSISTENT not in source.meta.features:
        return {}
    out: dict[int, list[dict]] = {}
    for path in sorted((Path(source.root) / "data").glob("*/*.parquet")):
        table = pq.read_table(path, columns=["episode_index", LANGUAGE_PERSISTENT])
        episodes = table.column("episode_index").to_numpy()
        eps, first = np.unique(episodes, return_index=True)  # the rows repeat on every frame
        values = table.column(LANGUAGE_PERSISTENT).take(first).to_pylist()
        for ep, value in zip(eps.tolist(), values, strict=True):
            out.setdefault(int(ep), [dict(r) for r in (value or [])])
    return out


def _read_source_columns(source) -> dict[str, np.ndarray] | None:
    """The source's own annotation columns by global index, when it has all three (else None)."""
    if not all(k in source.meta.features for k in ANNOTATION_FEATURES):
        return None
    import pandas as pd

    cols = ["index", *ANNOTATION_FEATURES]
    df = pd.concat(
        [pd.read_parquet(p, columns=cols) for p in sorted((Path(source.root) / "data").glob("*/*.parquet"))]
    )
    order = df["index"].to_numpy()
    out = {}
    for name in ANNOTATION_FEATURES:
        values = np.zeros(int(source.meta.total_frames), dtype=ANNOTATION_FEATURES[name]["dtype"])
        values[order] = df[name].to_numpy().reshape(-1)
        out[name] = values
    return out


def _build_columns(
    source, annotations, library, keep_subtasks: bool = False, partial: bool = False
) -> tuple[dict[str, np.ndarray], dict[int, list[dict]]]:
    """Per-frame arrays in global ``index`` order and per-episode row lists, built once. Episodes
    without an annotation (``partial``) keep the source's columns (or unknown) and rows."""
    meta = source.meta
    total = int(meta.total_frames)
    previous = _read_source_columns(source) if partial else None
    if previous is not None:
        keyframe, skill, conf = previous[KEYFRAME], previous[SKILL_INDEX], previous[SKILL_CONFIDENCE]
    else:
        keyframe = np.zeros(total, dtype=bool)
        skill = np.full(total, UNKNOWN_SKILL, dtype=np.int64)
        conf = np.zeros(total, dtype=np.float32)
    filled = np.zeros(total, dtype=bool)
    timestamps = _all_timestamps(source)
    existing = _read_source_language(source)
    rows: dict[int, list[dict]] = {}
    for ep_idx in tqdm(range(meta.total_episodes), desc="Annotation columns", leave=False):
        ep = meta.episodes[ep_idx]
        lo, hi = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        filled[lo:hi] = True
        ann = annotations.get(ep_idx)
        if ann is None:  # partial: this episode stays as the source has it
            rows[ep_idx] = existing.get(ep_idx, [])
            continue
        keyframe[lo:hi] = ann.keyframe_mask()
        skill[lo:hi] = ann.skill_index
        conf[lo:hi] = ann.confidence
        if keep_subtasks:
            rows[ep_idx] = existing.get(ep_idx, [])
            continue
        others = [r for r in existing.get(ep_idx, []) if r.get("style") != SUBTASK_STYLE]
        ours = subtask_rows(ann, library, timestamps[lo:hi])
        rows[ep_idx] = sorted(others + ours, key=lambda r: r["timestamp"])  # stable: ties keep order
    if not filled.all():
        raise AnnotationMismatchError("Episode index ranges of the source do not cover every frame.")
    return {KEYFRAME: keyframe, SKILL_INDEX: skill, SKILL_CONFIDENCE: conf}, rows


def _check_previous_library(source, library: SkillLibrary) -> None:
    """A partial re-annotation keeps the source's skill indices: they must mean the same skills."""
    from kisa_lerobot.data.ground_truth import read_skill_library

    if not (Path(source.root) / SKILLS_META_FILE).is_file() or not all(
        k in source.meta.features for k in ANNOTATION_FEATURES
    ):
        return
    if read_skill_library(source.root).sha256() != library.sha256():
        raise AnnotationMismatchError(
            f"{source.repo_id} is annotated with another skill library ({SKILLS_META_FILE}), so the "
            "episodes left out would keep skill indices of that library; annotate every episode, or use "
            "the library the dataset was annotated with."
        )


def _all_timestamps(source) -> np.ndarray:
    """float32 timestamp of every frame, by global index, read straight from the parquet files."""
    import pandas as pd

    parts = [
        pd.read_parquet(p, columns=["index", "timestamp"])
        for p in sorted((Path(source.root) / "data").glob("*/*.parquet"))
    ]
    df = pd.concat(parts)
    out = np.zeros(int(source.meta.total_frames), dtype=np.float32)
    out[df["index"].to_numpy()] = df["timestamp"].to_numpy(dtype=np.float32)
    return out


def _write_annotation_stats(dataset, columns: Mapping[str, np.ndarray]) -> None:
    """Add our columns' stats to ``meta/stats.json`` the way ``recompute_stats`` computes them (per
    episode, then ``aggregate_stats``); the copied features keep the source's stats. (LeRobot 0.6's
    ``recompute_stats`` cannot run here: it ``np.stack``s every non-string column, and the per-frame
    ``language_events`` lists of a dataset annotated by ``lerobot-annotate`` differ in length.)"""
    from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
    from lerobot.datasets.io_utils import write_stats

    features = {name: dataset.meta.features[name] for name in columns}
    per_episode = []
    for ep in range(int(dataset.meta.total_episodes)):
        e = dataset.meta.episodes[ep]
        lo, hi = int(e["dataset_from_index"]), int(e["dataset_to_index"])
        per_episode.append(compute_episode_stats({k: v[lo:hi] for k, v in columns.items()}, features))
    stats = dict(dataset.meta.stats or {})
    aggregated = aggregate_stats(per_episode)  # keyed in a set's order, which differs between processes
    stats.update({name: aggregated[name] for name in columns})
    write_stats(stats, dataset.root)
    dataset.meta.stats = stats


def _skills_json(library: SkillLibrary, provenance: dict[str, Any], source) -> dict[str, Any]:
    doc = library.to_dict()
    doc["library_sha256"] = library.sha256()
    prov = default_provenance(**provenance)
    prov.setdefault("source_repo_id", source.repo_id)
    doc["provenance"] = prov
    try:
        json.dumps(doc)
    except TypeError as e:
        raise ValueError(
            f"provenance must be JSON-serialisable ({e}); pass plain numbers, strings, lists, dicts."
        ) from e
    return doc


def write_annotated_dataset(
    source,
    annotations: Mapping[int, EpisodeAnnotation],
    library: SkillLibrary,
    output_dir: str | Path,
    repo_id: str | None = None,
    provenance: dict | None = None,
    overwrite: bool = False,
    language_rows: bool = True,
    extra_meta_files: Mapping[str, str] | None = None,
    keep_subtasks: bool = False,
    partial: bool = False,
) -> Path:
    """Write ``source`` + annotations as a new dataset at ``output_dir`` and return its path.

    Every episode of the source needs an annotation of the right length, unless ``partial=True``:
    then the episodes left out keep what the source has (its annotation columns, or unknown skill
    and no keyframe, and its language rows). ``keep_subtasks=True`` keeps the source's subtask rows
    instead of writing ours (rows of other styles are always kept). ``overwrite=True`` replaces
    an existing ``output_dir`` (the new copy is complete before the old one is removed).
    ``language_rows=False`` writes the per-frame columns only (a source's ``language_persistent``
    is dropped too): a training copy for policies that read ``skill_index``, since LeRobot reads the
    per-frame list of rows with every sample (nearly doubling the cost of a streamed frame).
    """
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.language import LANGUAGE_PERSISTENT, language_feature_info

    output_dir = Path(output_dir).expanduser().resolve()
    _check_output(source, output_dir, overwrite)
    _check_annotations(source, annotations, library, partial)
    if partial:
        _check_previous_library(source, library)
    provenance = dict(provenance or {})
    # who wrote the language_persistent subtask rows: readers (kisa-report) compare those with ours
    provenance.setdefault(
        "subtask_rows", "none" if not language_rows else ("source" if keep_subtasks else "annotator")
    )
    skills_doc = _skills_json(library, provenance, source)
    annotations = {int(k): v for k, v in annotations.items()}
    columns, rows = _build_columns(source, annotations, library, keep_subtasks, partial)

    if repo_id is None:
        repo_id = f"{source.repo_id}_annotated"
    features: dict[str, tuple] = {name: (columns[name], dict(ANNOTATION_FEATURES[name])) for name in columns}
    if language_rows:
        features[LANGUAGE_PERSISTENT] = (
            lambda row, ep_idx, frame_idx: rows[int(ep_idx)],
            language_feature_info()[LANGUAGE_PERSISTENT],
        )
    # re-annotating an annotated dataset: replace our columns (and the persistent rows, merged above)
    remove = [k for k in (*columns, LANGUAGE_PERSISTENT) if k in source.meta.features]

    output_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp_parent = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.kisa-tmp-", dir=output_dir.parent))
    try:
        staged = tmp_parent / "dataset"
        with quiet_backend_probe():
            base = source
            if remove:  # dataset_tools refuses to add a column that exists, even one it is removing
                base = modify_features(source, remove_features=remove, output_dir=tmp_parent / "stripped")
            new = modify_features(base, add_features=features, output_dir=staged, repo_id=repo_id)
        _write_annotation_stats(new, columns)
        write_annotation_score(new, columns, library, skills_doc["provenance"])
        (staged / SKILLS_META_FILE).write_text(json.dumps(skills_doc, indent=2) + "\n", encoding="utf-8")
        for name, text in (extra_meta_files or {}).items():
            (staged / "meta" / name).write_text(text, encoding="utf-8")
        if output_dir.exists():  # overwrite=True (checked above): move the old copy aside first
            previous = tmp_parent / "previous"
            os.replace(output_dir, previous)
            try:
                os.replace(staged, output_dir)
            except OSError:
                os.replace(previous, output_dir)  # put the old copy back before reporting
                raise
        else:
            os.replace(staged, output_dir)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return output_dir
