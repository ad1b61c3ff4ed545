"""LeRobot's streaming dataset, with the study's whole-dataset shuffle buffer, on a real dataset."""

from __future__ import annotations

import pytest

from kisa_lerobot.data.synthetic import make_synthetic_dataset


@pytest.fixture(autouse=True)
def _restore_streaming_init():
    from lerobot.datasets.streaming_dataset import StreamingLeRobotDataset

    original = StreamingLeRobotDataset.__init__, StreamingLeRobotDataset.__iter__
    yield
    StreamingLeRobotDataset.__init__, StreamingLeRobotDataset.__iter__ = original


def _first_indices(root, count: int, **kwargs) -> list[int]:
    from lerobot.datasets.streaming_dataset import StreamingLeRobotDataset

    ds = StreamingLeRobotDataset("local/synthetic", root=root, max_num_shards=1, **kwargs)
    out = []
    for item in ds:
        out.append(int(item["index"]))
        if len(out) == count:
            return out
    return out


def test_whole_dataset_buffer_draws_from_every_episode(tmp_path):
    from kisa_lerobot.study.shuffle_buffer import use_streaming_shuffle_buffer

    lengths = [(8, 9, 8)] * 6  # 6 episodes of 25 frames
    ds, _, _ = make_synthetic_dataset(
        tmp_path / "d", num_episodes=6, segment_lengths=lengths, image_size=(8, 8), use_videos=False
    )
    total = ds.meta.total_frames
    episode_of = {i: i // 25 for i in range(total)}

    local = _first_indices(tmp_path / "d", 20, buffer_size=10)  # LeRobot's local shuffle, small buffer
    assert max(local) < 30  # only the first frames read so far can come out
    assert {episode_of[i] for i in local} <= {0, 1}

    use_streaming_shuffle_buffer(10)  # now the default, as lerobot-train builds the dataset
    assert _first_indices(tmp_path / "d", 20) == local

    use_streaming_shuffle_buffer(total)  # applied again: replaces the first one, not stacked on it
    whole = _first_indices(tmp_path / "d", total)
    assert sorted(whole) == list(range(total))  # one pass = a permutation of every frame
    assert len({episode_of[i] for i in whole[:20]}) >= 4
    assert _first_indices(tmp_path / "d", 20, buffer_size=10) == local  # an explicit size still wins
    with pytest.raises(ValueError, match="at least 1 frame"):
        use_streaming_shuffle_buffer(0)


def test_later_passes_of_a_whole_camera_less_dataset_reuse_its_frames(tmp_path):
    """The first pass reads every frame; later passes are new permutations of the same frames."""
    from lerobot.datasets.streaming_dataset import StreamingLeRobotDataset

    from kisa_lerobot.study.shuffle_buffer import use_streaming_shuffle_buffer

    kw = dict(num_episodes=4, segment_lengths=[(8, 9, 8)] * 4, use_videos=False)
    make_synthetic_dataset(tmp_path / "state", camera_keys=(), **kw)
    make_synthetic_dataset(tmp_path / "cam", image_size=(8, 8), **kw)
    reads = []
    read_frames = StreamingLeRobotDataset.make_frame

    def counted(self, iterator):
        for frame in read_frames(self, iterator):
            reads.append(int(frame["index"]))
            yield frame

    StreamingLeRobotDataset.make_frame = counted
    try:
        use_streaming_shuffle_buffer(100)
        ds = StreamingLeRobotDataset("local/synthetic", root=tmp_path / "state", max_num_shards=1)
        passes = [[(int(f["index"]), f) for f in ds] for _ in range(3)]
        assert len(reads) == 100  # read once
        for p in passes:
            assert sorted(i for i, _ in p) == list(range(100))
        assert len({tuple(i for i, _ in p) for p in passes}) == 3  # three different orders
        first = dict(passes[0])
        assert all(f is first[i] for i, f in passes[2])  # the same frames, not re-assembled

        reads.clear()
        cam = StreamingLeRobotDataset("local/synthetic", root=tmp_path / "cam", max_num_shards=1)
        for _ in range(2):
            assert sorted(int(f["index"]) for f in cam) == list(range(100))
        assert len(reads) == 200  # a dataset with a camera is read again at every pass
    finally:
        StreamingLeRobotDataset.make_frame = read_frames


def test_plain_lerobot_train_refuses_a_shuffle_buffer(tmp_path):
    from kisa_lerobot.study.policy_training import PolicyRun, train_runs

    run = PolicyRun(
        "lcbc",
        0,
        tmp_path / "d",
        "local/x",
        tmp_path / "o",
        2,
        4,
        num_workers=1,
        streaming=True,
        shuffle_buffer=100,
    )
    assert "--dataset.streaming=true" in run.command()
    with pytest.raises(ValueError, match="train_runs_warm"):
        train_runs([run])
    with pytest.raises(ValueError, match="streaming dataset only"):
        PolicyRun("lcbc", 0, tmp_path / "d", "local/x", tmp_path / "o", 2, 4, shuffle_buffer=100).command()
