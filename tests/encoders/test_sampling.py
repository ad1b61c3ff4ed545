import numpy as np
import pytest

from kisa_lerobot.encoders.sampling import EmptyEpisodeError, FrameSampling, to_native, to_sampled


def test_num_frames_spreads_evenly_with_endpoints():
    idx = FrameSampling(num_frames=100).sample_indices(1000)
    assert idx.shape == (100,) and idx.dtype == np.int64
    assert idx[0] == 0 and idx[-1] == 999
    assert np.all(np.diff(idx) > 0)
    gaps = np.diff(idx)
    assert gaps.min() >= 10 and gaps.max() <= 11  # 999 / 99 = 10.09


def test_num_frames_on_short_episode_keeps_every_frame_once():
    np.testing.assert_array_equal(FrameSampling(num_frames=100).sample_indices(37), np.arange(37))
    np.testing.assert_array_equal(FrameSampling(num_frames=5).sample_indices(5), np.arange(5))
    np.testing.assert_array_equal(FrameSampling(num_frames=3).sample_indices(6), [0, 2, 5])


def test_stride_always_includes_last_frame():
    np.testing.assert_array_equal(FrameSampling(stride=4).sample_indices(10), [0, 4, 8, 9])
    np.testing.assert_array_equal(FrameSampling(stride=3).sample_indices(10), [0, 3, 6, 9])
    np.testing.assert_array_equal(FrameSampling().sample_indices(4), [0, 1, 2, 3])
    np.testing.assert_array_equal(FrameSampling(stride=50).sample_indices(1), [0])


def test_ids_are_distinct():
    ids = {
        FrameSampling().id,
        FrameSampling(stride=1).id,
        FrameSampling(stride=4).id,
        FrameSampling(num_frames=100).id,
    }
    assert ids == {"all", "stride4", "n100"}


@pytest.mark.parametrize(
    "kw", [dict(stride=0), dict(stride=2, num_frames=10), dict(num_frames=1), dict(stride=1.5)]
)
def test_bad_configs(kw):
    with pytest.raises(ValueError):
        FrameSampling(**kw)


@pytest.mark.parametrize("length", [0, -3])
def test_empty_episode_is_an_error(length):
    with pytest.raises(EmptyEpisodeError, match="nothing to sample"):
        FrameSampling(num_frames=100).sample_indices(length)


@pytest.mark.parametrize(
    "sampling", [FrameSampling(num_frames=100), FrameSampling(stride=7), FrameSampling()]
)
@pytest.mark.parametrize("length", [1, 2, 99, 100, 101, 643])
def test_round_trip(sampling, length):
    idx = sampling.sample_indices(length)
    pos = np.arange(idx.size)
    np.testing.assert_array_equal(to_sampled(to_native(pos, idx), idx), pos)
    # any native frame maps to the nearest sampled frame
    frames = np.arange(length)
    near = to_native(to_sampled(frames, idx), idx)
    best = np.abs(frames[:, None] - idx[None, :]).min(axis=1)
    np.testing.assert_array_equal(np.abs(near - frames), best)


def test_to_sampled_ties_go_to_earlier_position():
    idx = np.array([0, 4, 8, 9])
    np.testing.assert_array_equal(to_sampled([2, 3, 6, 9], idx), [0, 1, 1, 3])


def test_out_of_range_is_an_error():
    idx = FrameSampling(stride=4).sample_indices(10)
    with pytest.raises(IndexError):
        to_native([4], idx)
    with pytest.raises(IndexError):
        to_sampled([10], idx)
    with pytest.raises(ValueError, match="strictly increasing"):
        to_sampled([1], np.array([0, 0, 2]))
