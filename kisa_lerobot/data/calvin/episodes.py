"""How CALVIN's annotated windows become long-horizon episodes with ground-truth subtasks.

CALVIN's play data is one long stream per recording; its language annotations are windows of
about 64 frames, each ending within a few frames of the moment its task was achieved (CALVIN's
annotator checks that the task is not yet done 16 frames before the window's end). The window's
start is arbitrary (the annotator trims a random 16-32 frames off some windows). So the
informative event is the window's END: that is the subtask's keyframe.

The rules, applied per recording (``ep_start_end_ids.npy``) to the windows sorted by their end:

- A **run** is a sequence of windows in which each window starts at most ``max_gap`` frames after
  the previous window's end (overlapping windows are allowed). A longer gap, or a new recording,
  cuts the run.
- A run is cut into **episodes** of at most ``max_subtasks`` windows; each later piece of a run
  starts on the frame after the previous piece's last keyframe, so the run's frames stay covered.
  The first episode of a run starts at its first window's start.
- **Frames between windows** (a gap up to ``max_gap``, and the part of a window that overlaps the
  previous one) belong to the FOLLOWING subtask: segment ``k`` runs from the frame after keyframe
  ``k-1`` to keyframe ``k``, as in every kisa-lerobot dataset and in Playtable's demos, and every
  frame of an episode has a known skill (kisa-train skips episodes with unlabelled frames).
- A window that ends on the same frame as the one before it (two subtasks cannot finish on one
  frame; CALVIN holds near-duplicate windows) is dropped; the earlier-starting one is kept.
- Episodes with fewer than ``min_subtasks`` windows are dropped.

Frames of a recording outside every episode (long stretches without annotation) are not converted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.data.calvin.raw import CalvinFormatError, Window


@dataclass(frozen=True)
class CalvinEpisode:
    """One output episode: CALVIN frames ``first..last`` (inclusive) and its windows, in order."""

    first: int
    last: int
    windows: tuple[Window, ...]

    @property
    def length(self) -> int:
        return self.last - self.first + 1

    @property
    def keyframes(self) -> list[int]:
        """Episode-relative keyframes: the end frame of each window."""
        return [w.end - self.first for w in self.windows]

    def summary(self) -> dict:
        return {
            "calvin_frames": [self.first, self.last],
            "windows": [
                {"annotation_index": w.index, "start": w.start, "end": w.end, "task": w.task, "ann": w.ann}
                for w in self.windows
            ],
        }


@dataclass
class EpisodePlan:
    episodes: list[CalvinEpisode]
    dropped_same_end: int = 0
    dropped_short: int = 0  # windows in episodes with fewer than min_subtasks windows
    settings: dict = field(default_factory=dict)

    @property
    def total_frames(self) -> int:
        return sum(e.length for e in self.episodes)


def _recording_of(window: Window, recordings: np.ndarray, source: str) -> int:
    r = int(np.searchsorted(recordings[:, 0], window.start, side="right")) - 1
    if r < 0 or window.end > recordings[r, 1]:
        raise CalvinFormatError(
            f"{source}: window {window.index} (frames {window.start}-{window.end}, {window.task!r}) does not "
            f"lie inside one recording of ep_start_end_ids.npy; the annotation does not belong to this split."
        )
    return r


def plan_episodes(
    windows: list[Window],
    recordings: np.ndarray,
    max_gap: int = 64,
    max_subtasks: int = 5,
    min_subtasks: int = 1,
    source: str = "auto_lang_ann.npy",
) -> EpisodePlan:
    """Cut ``windows`` into episodes by the rules of this module's docstring."""
    if max_gap < 0 or max_subtasks < 1 or not 1 <= min_subtasks <= max_subtasks:
        raise ConfigError(
            f"need max_gap >= 0 and 1 <= min_subtasks <= max_subtasks, got max_gap={max_gap}, "
            f"min_subtasks={min_subtasks}, max_subtasks={max_subtasks}."
        )
    keyed = sorted(
        ((_recording_of(w, recordings, source), w) for w in windows),
        key=lambda rw: (rw[0], rw[1].end, rw[1].start, rw[1].index),
    )
    plan = EpisodePlan(
        [], settings={"max_gap": max_gap, "max_subtasks": max_subtasks, "min_subtasks": min_subtasks}
    )
    pieces: list[tuple[int, list[Window]]] = []  # (first frame, windows)
    prev_rec, prev_end = None, None
    for rec, w in keyed:
        if rec == prev_rec and w.end == prev_end:
            plan.dropped_same_end += 1
            continue
        continues = rec == prev_rec and w.start - prev_end - 1 <= max_gap
        if continues and len(pieces[-1][1]) < max_subtasks:
            pieces[-1][1].append(w)
        else:
            pieces.append((prev_end + 1 if continues else w.start, [w]))
        prev_rec, prev_end = rec, w.end
    for first, ws in pieces:
        if len(ws) < min_subtasks:
            plan.dropped_short += len(ws)
            continue
        plan.episodes.append(CalvinEpisode(first, ws[-1].end, tuple(ws)))
    return plan


def balanced_chunks(lengths: list[int], parts: int) -> list[range]:
    """Split episodes (by their frame counts) into ``parts`` contiguous ranges of about equal frames,
    so each rank converts a similar amount and the merged dataset keeps the plan's episode order."""
    total = sum(lengths)
    bounds = [0]
    cum = np.cumsum(lengths) if lengths else np.zeros(0)
    for r in range(1, parts):
        bounds.append(max(bounds[-1], int(np.searchsorted(cum, total * r / parts, side="left")) + 1))
    bounds.append(len(lengths))
    bounds = [min(b, len(lengths)) for b in bounds]
    return [range(bounds[r], max(bounds[r], bounds[r + 1])) for r in range(parts)]
