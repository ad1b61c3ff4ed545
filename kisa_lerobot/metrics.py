"""Keyframe and skill metrics of the paper (Table 1 / Table 3), with the matching rules made explicit.

Definitions (keyframes are frame indices where a subtask finishes; both lists include the final frame
when the annotation ends there):

- number error: ``|K_pred - K_gt| / K_gt``.
- F1 at a tolerance: predicted and ground-truth keyframes are matched ONE-TO-ONE (each ground-truth
  keyframe at most once; the official code lets one prediction match several) by a maximum-cardinality
  assignment among pairs at distance <= tolerance, ties broken by the smallest total distance
  (``scipy.optimize.linear_sum_assignment``). precision = matches / K_pred, recall = matches / K_gt.
  Both lists empty -> 1.0; exactly one empty -> 0.0.
- MAE: mean absolute frame distance of the one-to-one assignment of minimum total distance WITHOUT a
  tolerance (the paper's MAE, 11.2 frames on a 100-frame timeline, is far beyond its +-2 window, so it
  is not restricted to F1 matches). With unequal counts only ``min(K_pred, K_gt)`` pairs exist: the
  surplus keyframes are charged by the number error and F1, not by MAE. No pair (one list empty) ->
  NaN, which ``aggregate`` skips and counts; both empty -> 0.
- strict figures (``strict_*``, reported first): every method closes its last segment on the episode's
  last frame and every ground truth has a keyframe there, so the figures above hand out one free match
  per episode (a method that predicts only the last frame scores F1 = 2 / (K + 1) and MAE 0). The strict
  F1 drops the last frame from BOTH lists and scores the interior keyframes only (both interior lists
  empty -> 1.0: a one-segment episode predicted as one segment); the strict MAE is the mean distance of
  the pairs that strict F1 matched (NaN when none matched, i.e. it is bounded by the tolerance and says
  how close the found keyframes are; F1 says how many were found). The all-keyframe figures stay as the
  paper-compatible columns.
- top-1: fraction of frames whose predicted skill equals the ground truth (unknown = wrong).
- mirror-pair error: fraction of frames (same denominator as top-1) labelled with the MIRROR partner of
  their true skill: the same family, the direction or end state swapped (``slider_door_left`` for
  ``slider_door_right``, ``turn_off_led`` for ``turn_on_led``; ``mirror_partners`` finds them by name).
  top-1 + mirror error is the accuracy with direction / state forgiven.
- confusion: frames of each true skill (rows) by predicted skill (columns, the last one = unknown).
- The paper's protocol: every video resampled to 100 frames with its keyframes kept, i.e. frame ``k``
  of ``T`` maps to ``round(k * 99 / (T - 1))``; tolerance +-2 on that timeline. Native-frame figures use
  the same window scaled to the episode (``round(2 * (T - 1) / 99)``, at least 1) unless one is given.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from scipy.optimize import linear_sum_assignment

PAPER_NUM_FRAMES = 100
PAPER_TOLERANCE = 2


def _kf(values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.int64).reshape(-1)
    return arr


def number_error(pred, gt) -> float:
    pred, gt = _kf(pred), _kf(gt)
    if gt.size == 0:
        raise ValueError("number_error is undefined for an episode without ground-truth keyframes.")
    return abs(pred.size - gt.size) / gt.size


def match_keyframes(pred, gt, tolerance: float) -> np.ndarray:
    """int64 [M, 2] of (pred position, gt position) pairs, one-to-one, all within ``tolerance``."""
    pred, gt = _kf(pred), _kf(gt)
    if pred.size == 0 or gt.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    dist = np.abs(pred[:, None] - gt[None, :]).astype(np.float64)
    inside = dist <= tolerance
    # A cost above any sum of in-window distances makes the assignment maximise the match count first.
    big = (tolerance + 1.0) * (min(pred.size, gt.size) + 1)
    rows, cols = linear_sum_assignment(np.where(inside, dist, big))
    keep = inside[rows, cols]
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def precision_recall_f1(pred, gt, tolerance: float) -> tuple[float, float, float]:
    pred, gt = _kf(pred), _kf(gt)
    if pred.size == 0 and gt.size == 0:
        return 1.0, 1.0, 1.0
    if pred.size == 0 or gt.size == 0:
        return 0.0, 0.0, 0.0
    m = len(match_keyframes(pred, gt, tolerance))
    p, r = m / pred.size, m / gt.size
    return p, r, (0.0 if m == 0 else 2 * p * r / (p + r))


def mean_absolute_error(pred, gt) -> float:
    pred, gt = _kf(pred), _kf(gt)
    if pred.size == 0 and gt.size == 0:
        return 0.0
    if pred.size == 0 or gt.size == 0:
        return float("nan")
    dist = np.abs(pred[:, None] - gt[None, :]).astype(np.float64)
    rows, cols = linear_sum_assignment(dist)
    return float(dist[rows, cols].mean())


def interior_keyframes(keyframes, length: int) -> np.ndarray:
    """The keyframes other than the episode's last frame (``length - 1``): the ones a method must find."""
    kf = _kf(keyframes)
    return kf[kf != length - 1]


def matched_mae(pred, gt, tolerance: float) -> float:
    """Mean absolute distance of the one-to-one pairs F1 matched within ``tolerance``; NaN if none."""
    pred, gt = _kf(pred), _kf(gt)
    pairs = match_keyframes(pred, gt, tolerance)
    if len(pairs) == 0:
        return float("nan")
    return float(np.abs(pred[pairs[:, 0]] - gt[pairs[:, 1]]).mean())


def strict_scores(pred_interior, gt_interior, tolerance: float) -> dict[str, float]:
    """Precision, recall, F1 and matched-pair MAE of interior keyframe lists (``interior_keyframes``)."""
    p, r, f = precision_recall_f1(pred_interior, gt_interior, tolerance)
    return {"precision": p, "recall": r, "f1": f, "mae": matched_mae(pred_interior, gt_interior, tolerance)}


def top1_accuracy(pred_skills, gt_skills) -> float:
    pred, gt = np.asarray(pred_skills).reshape(-1), np.asarray(gt_skills).reshape(-1)
    if pred.shape != gt.shape or gt.size == 0:
        raise ValueError(f"top-1 needs one predicted skill per frame: got {pred.shape} vs {gt.shape}.")
    return float(np.mean(pred == gt))


# tokens whose swap turns a skill name into its mirror partner (direction or end state)
MIRROR_TOKENS = (("left", "right"), ("on", "off"), ("open", "close"), ("stack", "unstack"), ("up", "down"))


def mirror_partners(names) -> np.ndarray:
    """int64 [S]: for each skill name the index of its mirror partner (-1 if none): the name with
    exactly one ``_``-separated token swapped by ``MIRROR_TOKENS`` (``push_block_left`` <->
    ``push_block_right``)."""
    swap = {a: b for pair in MIRROR_TOKENS for a, b in (pair, pair[::-1])}
    index = {n: i for i, n in enumerate(names)}
    out = np.full(len(index), -1, dtype=np.int64)
    for i, name in enumerate(names):
        tokens = name.split("_")
        for j, tok in enumerate(tokens):
            partner = "_".join([*tokens[:j], swap.get(tok, tok), *tokens[j + 1 :]])
            if tok in swap and partner in index:
                out[i] = index[partner]
    return out


def mirror_error(pred_skills, gt_skills, partners) -> float:
    """Fraction of frames predicted as their true skill's mirror partner (``mirror_partners``)."""
    pred, gt = np.asarray(pred_skills).reshape(-1), np.asarray(gt_skills).reshape(-1)
    if pred.shape != gt.shape or gt.size == 0:
        raise ValueError(f"mirror error needs one predicted skill per frame: got {pred.shape} vs {gt.shape}.")
    partners = np.asarray(partners, dtype=np.int64)
    known = gt >= 0
    partner = np.full(gt.shape, -1, dtype=np.int64)
    partner[known] = partners[gt[known]]
    return float(np.mean((partner >= 0) & (pred == partner)))


def confusion_counts(pred_skills, gt_skills, num_skills: int) -> np.ndarray:
    """int64 [S, S + 1]: frames of true skill r predicted as c (column S = unknown / not named);
    frames whose true skill is unknown are left out."""
    pred, gt = np.asarray(pred_skills).reshape(-1), np.asarray(gt_skills).reshape(-1)
    if pred.shape != gt.shape:
        raise ValueError(f"confusion needs one predicted skill per frame: got {pred.shape} vs {gt.shape}.")
    keep = gt >= 0
    col = np.where(pred[keep] >= 0, pred[keep], num_skills)
    out = np.zeros((num_skills, num_skills + 1), dtype=np.int64)
    np.add.at(out, (gt[keep], col), 1)
    return out


def resample_keyframes(keyframes, length: int, num_frames: int = PAPER_NUM_FRAMES) -> np.ndarray:
    """Native keyframes of a ``length``-frame episode on a ``num_frames`` timeline (paper protocol)."""
    kf = _kf(keyframes)
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}.")
    if length == 1:
        return np.zeros_like(kf)
    return np.rint(kf * (num_frames - 1) / (length - 1)).astype(np.int64)


def native_tolerance(
    length: int, tolerance: float = PAPER_TOLERANCE, num_frames: int = PAPER_NUM_FRAMES
) -> int:
    """The paper's window expressed in native frames of a ``length``-frame episode (>= 1)."""
    return max(1, int(round(tolerance * (length - 1) / (num_frames - 1))))


def episode_metrics(
    pred_keyframes,
    gt_keyframes,
    length: int,
    pred_skills=None,
    gt_skills=None,
    tolerance: float = PAPER_TOLERANCE,
    num_frames: int = PAPER_NUM_FRAMES,
    native_window: int | None = None,
    mirror_of=None,
) -> dict[str, float]:
    """All figures for one episode: ``*_100`` on the resampled timeline, ``*_native`` on frames;
    ``strict_*`` on interior keyframes (the last frame dropped from both lists); with skills and
    ``mirror_of`` (``mirror_partners`` of the library) also ``mirror_error``."""
    pred, gt = _kf(pred_keyframes), _kf(gt_keyframes)
    pr, gr = resample_keyframes(pred, length, num_frames), resample_keyframes(gt, length, num_frames)
    window = native_tolerance(length, tolerance, num_frames) if native_window is None else native_window
    p100, r100, f100 = precision_recall_f1(pr, gr, tolerance)
    pn, rn, fn = precision_recall_f1(pred, gt, window)
    # the last frame is dropped on native frames, so an interior keyframe that rounds onto 99 still counts
    pi, gi = interior_keyframes(pred, length), interior_keyframes(gt, length)
    s100 = strict_scores(
        resample_keyframes(pi, length, num_frames), resample_keyframes(gi, length, num_frames), tolerance
    )
    sn = strict_scores(pi, gi, window)
    out = {
        **{f"strict_{k}_100": v for k, v in s100.items()},
        **{f"strict_{k}_native": v for k, v in sn.items()},
        "number_error": number_error(pred, gt),
        "precision_100": p100,
        "recall_100": r100,
        "f1_100": f100,
        "mae_100": mean_absolute_error(pr, gr),
        "precision_native": pn,
        "recall_native": rn,
        "f1_native": fn,
        "mae_native": mean_absolute_error(pred, gt),
    }
    if pred_skills is not None and gt_skills is not None:
        out["top1"] = top1_accuracy(pred_skills, gt_skills)
        if mirror_of is not None:
            out["mirror_error"] = mirror_error(pred_skills, gt_skills, mirror_of)
    return out


def aggregate(rows: Iterable[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Per metric: ``mean``, ``std`` (sample std, ddof=1; 0 for a single value) and ``n`` over the
    finite values (episodes or seeds), plus ``missing`` = how many were NaN (e.g. MAE with no pair)."""
    rows = list(rows)
    keys = sorted({k for r in rows for k in r})
    out = {}
    for k in keys:
        vals = np.array([r[k] for r in rows if k in r], dtype=np.float64)
        finite = vals[np.isfinite(vals)]
        out[k] = {
            "mean": float(finite.mean()) if finite.size else float("nan"),
            "std": float(finite.std(ddof=1)) if finite.size > 1 else 0.0,
            "n": int(finite.size),
            "missing": int(vals.size - finite.size),
        }
    return out


def selection_score(figures: Mapping[str, float], prefix: str = "") -> float:
    """The score that picks a checkpoint or a rule on validation: the mean of strict F1@100 and
    top-1 (``prefix``: of keys such as ``val_strict_f1_100``)."""
    return 0.5 * (figures[f"{prefix}strict_f1_100"] + figures[f"{prefix}top1"])


def format_mean_std(stats: Mapping[str, float], scale: float = 1.0, digits: int = 1) -> str:
    """``"85.2 ± 1.3"`` from an ``aggregate`` entry (``scale=100`` for percentages)."""
    return f"{stats['mean'] * scale:.{digits}f} ± {stats['std'] * scale:.{digits}f}"
