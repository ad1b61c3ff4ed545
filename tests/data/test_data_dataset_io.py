import numpy as np
import pytest
from data_helpers import CAMERA

from kisa_lerobot.data.dataset_io import (
    CameraKeyError,
    DatasetNotFoundError,
    camera_keys,
    iter_episodes,
    open_dataset,
)
from kisa_lerobot.data.synthetic import _SKILLS, make_synthetic_dataset


def test_open_dataset_offline_from_root(synthetic):
    _, truth, _, root = synthetic
    ds = open_dataset(root=root)
    assert ds.meta.total_episodes == 3 and ds.meta.total_frames == sum(a.length for a in truth.values())
    assert camera_keys(ds) == [CAMERA]


def test_open_dataset_refuses_a_folder_without_a_dataset(tmp_path):
    with pytest.raises(DatasetNotFoundError, match="no meta/info.json"):
        open_dataset(root=tmp_path / "nothing")
    assert not (tmp_path / "nothing").exists()  # LeRobot would have created it and tried the hub
    with pytest.raises(DatasetNotFoundError):
        open_dataset()


def test_iter_episodes_decodes_every_frame_once_per_episode(synthetic):
    dataset, truth, _, _ = synthetic
    episodes = list(iter_episodes(dataset, CAMERA))
    assert [e.episode_index for e in episodes] == [0, 1, 2]
    for ep in episodes:
        n = truth[ep.episode_index].length
        assert ep.length == n and ep.frames.shape == (n, 48, 64, 3) and ep.frames.dtype == np.uint8
        assert ep.state.shape == (n, 4) and ep.action.shape == (n, 2)
        assert ep.timestamps.dtype == np.float32
        np.testing.assert_array_equal(ep.timestamps, (np.arange(n) / 10).astype(np.float32))
        assert ep.task == dataset.meta.episodes[ep.episode_index]["tasks"][0]
    # the same pixels as LeRobot's own frame-by-frame access, at a few frames of the middle episode
    lo = int(dataset.meta.episodes[1]["dataset_from_index"])
    for f in (0, 7, episodes[1].length - 1):
        item = dataset[lo + f]
        ref = (item[CAMERA].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(episodes[1].frames[f], ref)
        np.testing.assert_allclose(episodes[1].state[f], item["observation.state"].numpy())


def test_frames_show_the_skill_colour_in_rgb_order(synthetic):
    dataset, truth, _, _ = synthetic
    ep = next(iter_episodes(dataset, CAMERA, episodes=[0]))
    for seg in truth[0].segments:
        colour = np.array(_SKILLS[seg.skill][2], dtype=float)
        mean = ep.frames[seg.start : seg.end + 1].reshape(-1, 3).mean(0)
        # the background is tinted with the skill colour: its dominant channel is the colour's
        assert np.argmax(mean - mean.mean()) == np.argmax(colour - colour.mean())


def test_resize_subset_and_no_camera(synthetic):
    dataset, truth, _, _ = synthetic
    eps = list(iter_episodes(dataset, CAMERA, resize=(24, 32), episodes=[2, 0]))
    assert [e.episode_index for e in eps] == [2, 0]
    assert eps[0].frames.shape == (truth[2].length, 24, 32, 3) and eps[0].frames.dtype == np.uint8
    full = next(iter_episodes(dataset, CAMERA, episodes=[2])).frames
    # antialiased downscale: each output pixel is close to the mean of its 2x2 input block
    block = full.reshape(full.shape[0], 24, 2, 32, 2, 3).mean((2, 4))
    assert np.abs(block - eps[0].frames).mean() < 6
    no_cam = next(iter_episodes(dataset, None, episodes=[1]))
    assert no_cam.frames is None and no_cam.length == truth[1].length
    with pytest.raises(IndexError, match="episodes 0..2"):
        next(iter_episodes(dataset, None, episodes=[3]))


def test_missing_camera_lists_available_keys(synthetic):
    dataset = synthetic[0]
    with pytest.raises(CameraKeyError) as info:
        next(iter_episodes(dataset, "observation.images.wrist"))
    assert isinstance(info.value, KeyError)
    assert "observation.images.wrist" in str(info.value) and f"['{CAMERA}']" in str(info.value)


def test_image_dataset_with_two_cameras(tmp_path):
    cams = ("observation.images.top", "observation.images.side")
    ds, truth, _ = make_synthetic_dataset(
        tmp_path / "img", num_episodes=2, segment_lengths=((3, 4), (5, 2)), camera_keys=cams, use_videos=False
    )
    assert camera_keys(ds) == list(cams)
    top, side = (next(iter_episodes(ds, c, episodes=[1])) for c in cams)
    assert top.frames.shape == (7, 48, 64, 3)
    # PNG is lossless: the second camera is exactly the mirrored first one
    np.testing.assert_array_equal(side.frames, top.frames[:, :, ::-1])


def test_dataset_opened_on_a_subset_of_episodes(synthetic):
    _, truth, _, root = synthetic
    ds = open_dataset(root=root, episodes=[2])
    (ep,) = list(iter_episodes(ds, CAMERA))
    assert ep.episode_index == 2 and ep.frames.shape[0] == truth[2].length
    full = next(iter_episodes(synthetic[0], CAMERA, episodes=[2]))
    np.testing.assert_array_equal(ep.frames, full.frames)
    np.testing.assert_array_equal(ep.state, full.state)
