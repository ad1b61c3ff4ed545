"""Reading annotations back out of a dataset: how training and evaluation get ground truth.

Two sources, in order of preference:

1. our columns ``keyframe`` / ``skill_index`` / ``skill_confidence`` (written by ``writer``). The
   segment boundaries come from the ``language_persistent`` subtask rows when they agree with the
   columns (our writer writes one row per segment, so boundaries between two segments of the same
   skill survive; rows whose text is not the columns' skill there, e.g. another tool's subtasks,
   are ignored); otherwise segments split wherever the skill changes and after every keyframe.
2. ``language_persistent`` rows of style ``"subtask"`` only (e.g. a dataset labelled by LeRobot's own
   ``lerobot-annotate`` or by hand): each row starts a segment at the frame whose stored timestamp is
   nearest to the row's; ``content`` is mapped to a skill through the library (name or any
   instruction; ``None`` = unknown, -1), or through ``text_map`` for texts in other words (built by
   ``kisa_lerobot.pipeline.label_mapping`` from the text encoder). Frames before the first row are
   unknown. Keyframes are the end frames of the segments of known skill, confidence is 1.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from kisa_lerobot.cli import UserError
from kisa_lerobot.data.annotation import EpisodeAnnotation, Segment
from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX, SKILLS_META_FILE, UNKNOWN_SKILL
from kisa_lerobot.data.skill_library import SkillLibrary, SkillLibraryError

SUBTASK_STYLE = "subtask"


class NoAnnotationsError(UserError, ValueError):
    """The dataset carries neither our columns nor subtask rows."""


def read_skills_metadata(dataset_root: str | Path) -> dict:
    """The whole ``meta/skills.json`` document (library + ``provenance``)."""
    path = Path(dataset_root) / SKILLS_META_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} does not exist: this dataset was not written by kisa-lerobot. Pass the skill library "
            "explicitly (SkillLibrary.load(path)) or annotate the dataset first."
        )
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise SkillLibraryError(
            f"{path} is not valid JSON ({e}); rewrite it with write_annotated_dataset."
        ) from e


def read_skill_library(dataset_root: str | Path) -> SkillLibrary:
    """The skill library stored with an annotated dataset (``meta/skills.json``)."""
    doc = read_skills_metadata(dataset_root)
    try:
        return SkillLibrary.from_dict(doc)
    except SkillLibraryError as e:
        raise SkillLibraryError(f"{Path(dataset_root) / SKILLS_META_FILE}: {e}") from e


def _read_frames(dataset, columns: list[str]):
    import pandas as pd

    files = sorted((Path(dataset.root) / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"No data parquet files under {Path(dataset.root) / 'data'}.")
    df = pd.concat([pd.read_parquet(p, columns=columns) for p in files], ignore_index=True)
    return df.sort_values("index", kind="stable").reset_index(drop=True)


def _subtask_rows(value) -> list[dict]:
    rows = [dict(r) for r in (value if value is not None else []) if r.get("style") == SUBTASK_STYLE]
    return sorted(rows, key=lambda r: float(r["timestamp"]))


def _starts_from_rows(rows: list[dict], timestamps: np.ndarray) -> list[tuple[int, dict]]:
    """(start frame, row) per row: the frame whose stored timestamp is nearest the row's."""
    out: list[tuple[int, dict]] = []
    for r in rows:
        frame = int(np.argmin(np.abs(timestamps.astype(np.float64) - float(r["timestamp"]))))
        if out and out[-1][0] == frame:
            out[-1] = (frame, r)  # two rows on one frame: the later one wins, as in active_at
        else:
            out.append((frame, r))
    return out


def _segments_from_starts(starts: list[int], skill: np.ndarray) -> tuple[Segment, ...] | None:
    """Segments starting at ``starts`` (frame 0 added), or None if the skill is not constant inside."""
    n = len(skill)
    starts = sorted(set([0, *starts]))
    segs = []
    for a, b in zip(starts, [*starts[1:], n], strict=True):
        values = skill[a:b]
        if np.any(values != values[0]):
            return None
        segs.append(Segment(a, b - 1, int(values[0])))
    return tuple(segs)


def _segments_from_columns(keyframe: np.ndarray, skill: np.ndarray) -> tuple[Segment, ...]:
    n = len(skill)
    starts = set((np.flatnonzero(np.diff(skill) != 0) + 1).tolist())
    starts |= {int(k) + 1 for k in np.flatnonzero(keyframe) if k + 1 < n}
    segs = _segments_from_starts(sorted(starts), skill)
    assert segs is not None  # splitting at every skill change always gives constant segments
    return segs


def _reads_columns(features, from_rows: bool) -> bool:
    """Whether ``read_annotations`` takes the labels from our columns (present, and not ``from_rows``)."""
    return not from_rows and all(k in features for k in (KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE))


def reads_rows(dataset, from_rows: bool = False) -> bool:
    """Whether ``read_annotations`` takes this dataset's labels from its subtask rows (it has no
    columns of ours, or ``from_rows``): only then do the rows' words have to name library skills."""
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    features = dataset.meta.features
    return not _reads_columns(features, from_rows) and LANGUAGE_PERSISTENT in features


def read_annotations(
    dataset,
    library: SkillLibrary | None = None,
    from_rows: bool = False,
    text_map: Mapping[str, int] | None = None,
) -> dict[int, EpisodeAnnotation]:
    """Annotations of every (loaded) episode of ``dataset``, keyed by episode index.

    ``library`` is only needed for datasets that carry subtask rows but not our columns; by default it
    is read from the dataset's ``meta/skills.json``. ``from_rows=True`` reads the subtask rows alone
    even where our columns exist (e.g. another annotator's rows kept beside ours, to compare them).
    ``text_map``: skill index (or ``UNKNOWN_SKILL``) of subtask texts that name no library skill.
    """
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    features = dataset.meta.features
    has_columns = _reads_columns(features, from_rows)
    has_language = LANGUAGE_PERSISTENT in features
    if not has_columns and not has_language:
        raise NoAnnotationsError(
            f"Dataset {dataset.repo_id} at {dataset.root} carries no annotations: it has neither the columns "
            f"{KEYFRAME}/{SKILL_INDEX}/{SKILL_CONFIDENCE} nor {LANGUAGE_PERSISTENT} subtask rows. Annotate it "
            "first (kisa_lerobot.data.write_annotated_dataset, or the annotate command)."
        )
    cols = ["index", "episode_index", "frame_index", "timestamp"]
    cols += [KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE] if has_columns else []
    cols += [LANGUAGE_PERSISTENT] if has_language else []
    df = _read_frames(dataset, cols)

    if not has_columns and library is None:
        library = read_skill_library(dataset.root)
    if has_columns and has_language and library is None and (Path(dataset.root) / SKILLS_META_FILE).is_file():
        library = read_skill_library(dataset.root)
    wanted = None if dataset.episodes is None else {int(e) for e in dataset.episodes}

    out: dict[int, EpisodeAnnotation] = {}
    for ep_idx, ep_df in df.groupby("episode_index", sort=True):
        ep_idx = int(ep_idx)
        if wanted is not None and ep_idx not in wanted:
            continue
        ep_df = ep_df.sort_values("frame_index", kind="stable")
        n = len(ep_df)
        timestamps = ep_df["timestamp"].to_numpy(dtype=np.float32)
        rows = _subtask_rows(ep_df[LANGUAGE_PERSISTENT].iloc[0]) if has_language else []
        if has_columns:
            keyframe = ep_df[KEYFRAME].to_numpy(dtype=bool)
            skill = ep_df[SKILL_INDEX].to_numpy(dtype=np.int64)
            conf = ep_df[SKILL_CONFIDENCE].to_numpy(dtype=np.float32)
            starts = _starts_from_rows(rows, timestamps)
            if library is not None:  # only rows that agree with the columns: not another tool's subtasks
                starts = [(f, r) for f, r in starts if r.get("content") == _skill_text(library, skill[f])]
            segs = _segments_from_starts([f for f, _ in starts], skill) if starts else None
            if segs is None:
                segs = _segments_from_columns(keyframe, skill)
            out[ep_idx] = EpisodeAnnotation(ep_idx, n, np.flatnonzero(keyframe), skill, conf, segs)
        else:
            if not rows:
                raise NoAnnotationsError(
                    f"Episode {ep_idx} of {dataset.repo_id} has no {LANGUAGE_PERSISTENT} rows of style "
                    f"'{SUBTASK_STYLE}'; label every episode or drop the unlabelled ones."
                )
            out[ep_idx] = _annotation_from_rows(
                ep_idx, n, rows, timestamps, library, dataset.repo_id, text_map or {}
            )
    return out


def subtask_text_counts(dataset) -> Counter[str]:
    """How many subtask rows carry each distinct ``content`` over the dataset's episodes, in order of
    first appearance (rows are per episode: LeRobot repeats them on every frame)."""
    import pyarrow.parquet as pq
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    counts: Counter[str] = Counter()
    if LANGUAGE_PERSISTENT not in dataset.meta.features:
        return counts
    for path in sorted((Path(dataset.root) / "data").glob("*/*.parquet")):
        table = pq.read_table(path, columns=["episode_index", LANGUAGE_PERSISTENT])
        _, first = np.unique(table.column("episode_index").to_numpy(), return_index=True)
        for rows in table.column(LANGUAGE_PERSISTENT).take(first).to_pylist():
            for r in rows or []:
                if r.get("style") == SUBTASK_STYLE and r.get("content") is not None:
                    counts[str(r["content"])] += 1
    return counts


def subtask_texts(dataset) -> list[str]:
    """Every distinct ``content`` of the dataset's subtask rows, in order of first appearance: the
    skills of a dataset labelled by another tool (e.g. ``lerobot-annotate``), which has no library."""
    return list(subtask_text_counts(dataset))


def _skill_text(library: SkillLibrary, skill: int) -> str | None:
    """The ``content`` our writer gives a subtask row of ``skill`` (None for unknown)."""
    return None if int(skill) == UNKNOWN_SKILL or int(skill) >= len(library) else library.texts[int(skill)]


def _annotation_from_rows(
    ep_idx, n, rows, timestamps, library: SkillLibrary, repo_id, text_map: Mapping[str, int]
) -> EpisodeAnnotation:
    starts = _starts_from_rows(rows, timestamps)
    if starts[0][0] != 0:
        starts.insert(0, (0, {"content": None}))
    segs = []
    for k, (start, row) in enumerate(starts):
        end = starts[k + 1][0] - 1 if k + 1 < len(starts) else n - 1
        content = row.get("content")
        if content is None:
            skill = UNKNOWN_SKILL
        elif str(content) in text_map:
            skill = int(text_map[str(content)])
        else:
            try:
                skill = library.index_of_text(str(content))
            except KeyError:
                raise NoAnnotationsError(
                    f"Episode {ep_idx} of {repo_id}: subtask {content!r} is not a skill of the library "
                    f"{list(library.names)}; add it (as a name or instruction) to the library you pass, "
                    "or let kisa-train map it by meaning (--labels.enabled=true, the default)."
                ) from None
        segs.append(Segment(start, end, skill))
    keyframes = [s.end for s in segs if s.skill != UNKNOWN_SKILL]
    return EpisodeAnnotation.from_segments(ep_idx, n, segs, keyframes=keyframes)
