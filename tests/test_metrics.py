"""Exact metric values on hand-made keyframe lists, including unequal counts."""

import math

import numpy as np
import pytest

from kisa_lerobot.metrics import (
    aggregate,
    confusion_counts,
    episode_metrics,
    format_mean_std,
    interior_keyframes,
    match_keyframes,
    matched_mae,
    mean_absolute_error,
    mirror_error,
    mirror_partners,
    native_tolerance,
    number_error,
    precision_recall_f1,
    resample_keyframes,
    strict_scores,
    top1_accuracy,
)


def test_unequal_counts_one_to_one():
    gt, pred = [10, 20, 30, 99], [11, 19, 21, 60, 99]
    assert number_error(pred, gt) == 0.25
    # 19 and 21 both lie within 2 of 20, but 20 may be matched once: 3 matches, not 4.
    p, r, f1 = precision_recall_f1(pred, gt, tolerance=2)
    assert (p, r) == (3 / 5, 3 / 4)
    assert f1 == pytest.approx(2 / 3)
    # MAE: best one-to-one assignment of the 4 gt keyframes: 10-11, 20-19, 30-21, 99-99 -> 11 / 4.
    assert mean_absolute_error(pred, gt) == 2.75


def test_matching_maximises_the_number_of_matches():
    # Greedy nearest-first would pair 12 with 11 and leave 9 unmatched; the assignment finds 2 matches.
    pairs = match_keyframes([9, 12], [11, 14], tolerance=2)
    assert sorted(map(tuple, pairs.tolist())) == [(0, 0), (1, 1)]
    assert precision_recall_f1([9, 12], [11, 14], 2) == (1.0, 1.0, 1.0)
    assert precision_recall_f1([5], [11, 14], 2) == (0.0, 0.0, 0.0)


def test_empty_lists():
    assert precision_recall_f1([], [], 2) == (1.0, 1.0, 1.0)
    assert precision_recall_f1([], [3], 2) == (0.0, 0.0, 0.0)
    assert math.isnan(mean_absolute_error([], [3]))
    assert mean_absolute_error([], []) == 0.0
    assert number_error([], [3, 7]) == 1.0
    with pytest.raises(ValueError, match="ground-truth"):
        number_error([1], [])


def test_paper_protocol_resampling_and_native_window():
    assert resample_keyframes([61, 152, 300], length=301).tolist() == [20, 50, 99]
    assert native_tolerance(301) == 6
    m = episode_metrics(
        [58, 160, 300], [61, 152, 300], length=301, pred_skills=[0, 1, 1], gt_skills=[0, 1, 2]
    )
    # On 100 frames: pred -> [19, 53, 99], gt -> [20, 50, 99]: 2 matches within +-2.
    assert resample_keyframes([58, 160, 300], 301).tolist() == [19, 53, 99]
    assert m["f1_100"] == pytest.approx(2 / 3)
    assert m["mae_100"] == pytest.approx((1 + 3 + 0) / 3)
    # Native: window 6 frames: 58-61 (3) matched, 160-152 (8) not.
    assert m["f1_native"] == pytest.approx(2 / 3)
    assert m["mae_native"] == pytest.approx((3 + 8 + 0) / 3)
    assert m["number_error"] == 0.0
    assert m["top1"] == pytest.approx(2 / 3)


def test_top1_and_aggregate():
    assert top1_accuracy(np.array([0, 0, -1, 2]), np.array([0, 1, 2, 2])) == 0.5
    with pytest.raises(ValueError, match="one predicted skill per frame"):
        top1_accuracy([0, 1], [0])
    agg = aggregate([{"a": 1.0, "b": float("nan")}, {"a": 3.0, "b": 2.0}])
    assert agg["a"] == {"mean": 2.0, "std": pytest.approx(math.sqrt(2)), "n": 2, "missing": 0}
    assert agg["b"] == {"mean": 2.0, "std": 0.0, "n": 1, "missing": 1}
    assert format_mean_std(agg["a"], scale=100, digits=1) == "200.0 ± 141.4"


def test_a_method_that_predicts_only_the_last_frame_gets_no_strict_credit():
    gt = [20, 50, 99]  # length 100: the 100-frame timeline is the native one
    m = episode_metrics([99], gt, length=100)
    # paper-compatible: one free match -> F1 = 2 / (K + 1), MAE 0 over the single pair
    assert m["f1_100"] == pytest.approx(2 / (len(gt) + 1)) and m["mae_100"] == 0.0
    assert m["f1_native"] == pytest.approx(0.5) and m["mae_native"] == 0.0
    # strict: nothing interior predicted -> nothing found, and no matched pair to measure
    assert m["strict_f1_100"] == 0.0 and m["strict_recall_100"] == 0.0 and m["strict_f1_native"] == 0.0
    assert math.isnan(m["strict_mae_100"]) and math.isnan(m["strict_mae_native"])
    agg = aggregate([m, episode_metrics([20, 51, 99], gt, length=100)])
    assert agg["strict_f1_100"]["mean"] == pytest.approx(0.5)
    assert agg["strict_mae_100"] == {"mean": 0.5, "std": 0.0, "n": 1, "missing": 1}


def test_strict_scores_drop_the_last_frame_from_both_lists_and_mae_reads_matched_pairs():
    gt, pred = [10, 20, 30, 99], [11, 19, 21, 60, 99]
    m = episode_metrics(pred, gt, length=100)
    assert m["f1_100"] == pytest.approx(2 / 3) and m["mae_100"] == 2.75  # all keyframes, as before
    # interior: pred [11, 19, 21, 60] vs gt [10, 20, 30]: 2 one-to-one matches (11-10, 19/21-20)
    assert (m["strict_precision_100"], m["strict_recall_100"]) == (2 / 4, 2 / 3)
    assert m["strict_f1_100"] == pytest.approx(4 / 7)
    assert m["strict_mae_100"] == 1.0  # the two matched pairs, 1 frame each; 30 and 60 are F1's misses
    assert matched_mae(pred, gt, tolerance=2) == pytest.approx(2 / 3)  # 10-11, 20-19, 99-99
    assert interior_keyframes(pred, 100).tolist() == [11, 19, 21, 60]
    # one segment predicted as one segment: both interior lists empty, a perfect strict F1
    one = episode_metrics([49], [49], length=50)
    assert one["strict_f1_100"] == 1.0 and math.isnan(one["strict_mae_100"])
    assert strict_scores([], [], 2)["f1"] == 1.0


def test_strict_interior_is_chosen_on_native_frames():
    # 299 of 301 frames rounds onto the 100-frame timeline's last frame (99) but is not the last frame
    assert resample_keyframes([298, 299, 300], 301).tolist() == [98, 99, 99]
    m = episode_metrics([299, 300], [298, 300], length=301)
    assert m["strict_f1_100"] == 1.0 and m["strict_mae_100"] == 1.0  # 99 vs 98, still an interior pair
    assert m["strict_f1_native"] == 1.0 and m["strict_mae_native"] == 1.0


def test_mirror_partners_confusion_and_mirror_error():
    names = (
        "slider_door_right",
        "slider_door_left",
        "turn_on_led",
        "turn_off_led",
        "open_drawer",
        "close_drawer",
        "stack_block",
        "unstack_block",
        "lift_block_from_table",
    )
    assert mirror_partners(names).tolist() == [1, 0, 3, 2, 5, 4, 7, 6, -1]
    gt = np.array([0, 0, 0, 0, 2, 2, 8, 8, -1, -1])
    pred = np.array([0, 1, 1, -1, 3, 2, 8, 4, 3, 0])
    # frames 1, 2 (right -> left) and 4 (on -> off) are mirror errors; unknown true frames never are
    assert mirror_error(pred, gt, mirror_partners(names)) == pytest.approx(3 / 10)
    assert top1_accuracy(pred, gt) == pytest.approx(3 / 10)
    c = confusion_counts(pred, gt, len(names))
    assert c.shape == (9, 10) and c.sum() == 8  # the two frames of unknown true skill left out
    assert c[0, 0] == 1 and c[0, 1] == 2 and c[0, 9] == 1  # last column: predicted unknown
    assert c[2, 3] == 1 and c[2, 2] == 1 and c[8, 8] == 1 and c[8, 4] == 1
    m = episode_metrics([9], [9], 10, pred, gt, mirror_of=mirror_partners(names))
    assert m["mirror_error"] == pytest.approx(0.3) and "mirror_error" not in episode_metrics(
        [9], [9], 10, pred, gt
    )
