"""Peak parameters chosen on validation: by keyframe F1 alone, or by F1 and per-frame top-1."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.pipeline.episodes import LabelledEpisode
from kisa_lerobot.pipeline.predict import PeakSearchConfig, select_peak_config


def _episode_with_a_misleading_start():
    """Two true segments (skill 0 for frames 0-19, skill 1 for 20-39). The first 10 frames look like
    skill 1 and end in a low-prominence confidence peak (0.09) at frame 9: dropping that peak (high
    prominence) finds exactly the true keyframes but labels the whole first segment 1; keeping it
    adds one false keyframe and gets frames 10-19 right."""
    n = 40
    f = np.concatenate([np.linspace(0.9, 0.99, 10), np.linspace(0.5, 0.95, 10), np.linspace(0.3, 0.9, 20)])
    sim = np.zeros((n, 2))
    sim[:10, 1], sim[10:20, 0], sim[20:, 1] = f[:10], f[10:20], f[20:]
    truth = EpisodeAnnotation.from_segments(0, n, [(0, 19, 0), (20, 39, 1)])
    return sim, LabelledEpisode(0, np.arange(n), torch.zeros(n, 4), truth, [(0, 19, 0), (20, 39, 1)])


def test_the_criterion_decides_between_exact_keyframes_and_right_skills():
    sim, ep = _episode_with_a_misleading_start()
    grid = PeakSearchConfig(distances=[3], prominences=[0.05, 0.2], smoothings=[0.0])

    by_f1, summary = select_peak_config([sim], [ep], grid)
    assert by_f1.prominence == 0.2
    assert summary["val_f1_100"] == pytest.approx(1.0) and "val_top1" not in summary

    both, summary = select_peak_config([sim], [ep], replace(grid, criterion="f1_top1"))
    assert both.prominence == 0.05  # keyframes 9, 19, 39: F1 0.8, top-1 0.75 beats 1.0 / 0.5
    assert summary["val_f1_100"] == pytest.approx(0.8) and summary["val_top1"] == pytest.approx(0.75)
    assert summary["val_score"] == pytest.approx(0.775) and "top1" in summary["criterion"]

    with pytest.raises(ValueError, match="criterion='top5'"):
        select_peak_config([sim], [ep], replace(grid, criterion="top5"))


def test_the_strict_criterion_does_not_reward_predicting_only_the_last_frame():
    """Truth: keyframes 19 and 39 of 40. Four small bumps (prominence 0.1) at 5, 12, 19, 30: a high
    prominence keeps none of them (only the last frame closes the episode: F1@100 2/3 from the free
    match, strict 0); a low one keeps all four (one true interior keyframe among them: F1@100 0.57,
    strict 0.4). The paper-compatible criterion picks the first, the strict one the second."""
    n = 40
    f = np.full(n, 0.5)
    f[[5, 12, 19, 30]] = 0.6
    f[33:] = np.linspace(0.5, 0.9, n - 33)
    sim = np.zeros((n, 2))
    sim[:20, 0], sim[20:, 1] = f[:20], f[20:]
    truth = EpisodeAnnotation.from_segments(0, n, [(0, 19, 0), (20, 39, 1)])
    ep = LabelledEpisode(0, np.arange(n), torch.zeros(n, 4), truth, [(0, 19, 0), (20, 39, 1)])
    grid = PeakSearchConfig(distances=[3], prominences=[0.05, 0.2], smoothings=[0.0])

    paper, summary = select_peak_config([sim], [ep], grid)
    assert paper.prominence == 0.2
    assert summary["val_f1_100"] == pytest.approx(2 / 3) and summary["val_strict_f1_100"] == 0.0
    strict, summary = select_peak_config([sim], [ep], replace(grid, criterion="strict_f1"))
    assert strict.prominence == 0.05
    assert summary["val_strict_f1_100"] == pytest.approx(0.4) and summary["val_f1_100"] == pytest.approx(
        4 / 7
    )
