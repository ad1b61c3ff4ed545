"""UVD recovers waypoint boundaries of a trajectory through orthogonal waypoints."""

import numpy as np
import pytest

from kisa_lerobot.baselines.uvd import UVDConfig, kernel_smooth, uvd_keyframes, uvd_segment


def _waypoint_trajectory(seg_lens, dim=12, noise=0.01, seed=0):
    """Straight lines between orthonormal waypoints: the distance to the current goal peaks exactly at
    the waypoint where the previous subtask ended."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(dim, len(seg_lens) + 1)))
    points, ends, t = [], [], 0
    for k, n in enumerate(seg_lens):
        p = np.linspace(0, 1, n + 1)[1:, None] if k else np.linspace(0, 1, n)[:, None]
        points.append((1 - p) * q[:, k] + p * q[:, k + 1])
        t += len(p)
        ends.append(t - 1)
    x = np.concatenate(points) * 5.0
    return x + noise * rng.normal(size=x.shape), ends


def test_kernel_smoothing_is_nadaraya_watson():
    y = np.array([0.0, 0.0, 3.0, 0.0, 0.0])
    w = np.exp(-0.08 * (np.arange(5)[:, None] - np.arange(5)[None, :]) ** 2)
    np.testing.assert_allclose(kernel_smooth(y, 0.08), w @ y / w.sum(1))


def test_uvd_recovers_boundaries():
    x, ends = _waypoint_trajectory([40, 35, 45, 30])
    kf = uvd_keyframes(x)
    assert kf[-1] == len(x) - 1 and len(kf) == len(ends)
    assert np.all(np.abs(kf - np.array(ends)) <= 2), (kf, ends)
    seg = uvd_segment(x)
    assert seg.segment_skills.tolist() == [-1] * len(ends)


def test_min_interval_rule_and_bad_input():
    x, _ = _waypoint_trajectory([15, 15, 15])  # every subtask shorter than 18 frames
    assert uvd_keyframes(x).tolist() == [len(x) - 1]
    assert len(uvd_keyframes(x, UVDConfig(min_interval=8))) == 3
    with pytest.raises(ValueError, match="non-finite"):
        uvd_keyframes(np.full((30, 3), np.nan))
