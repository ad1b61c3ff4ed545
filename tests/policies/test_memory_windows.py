"""``--policy.window_loading=memory``: the history windows gathered from in-memory columns are LeRobot's.

- Frame by frame on a real LeRobot dataset, against ``LeRobotDataset(delta_timestamps=...)`` with past
  AND future offsets, so the padding at both episode edges is compared too.
- Through the policies' own preprocessors (built by LeRobot's ``make_policy`` /
  ``make_pre_post_processors``): a memory-mode batch equals the delta_timestamps batch after
  normalisation (skills included).
- A preprocessor handed another dataset's frames refuses them with the fix.
"""

from __future__ import annotations

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.processor.converters import batch_to_transition, transition_to_batch
from lerobot.utils.collate import lerobot_collate_fn
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.policy_common.windows import (
    HistoryWindowStep,
    WindowTableError,
    gather_windows,
    load_window_table,
)

REPO = "local/policy_annotated"
KEYS = ["observation.state", "observation.environment_state", "action"]


def test_windows_equal_lerobot_delta_timestamps_with_padding_at_both_edges(annotated_dataset_root):
    offsets = [-4, -3, -2, -1, 0, 1, 2]
    meta = LeRobotDatasetMetadata(REPO, root=annotated_dataset_root)
    ds = LeRobotDataset(
        REPO,
        root=annotated_dataset_root,
        delta_timestamps={k: [o / meta.fps for o in offsets] for k in KEYS},
        video_backend="pyav",
    )
    table = load_window_table(annotated_dataset_root, KEYS)
    assert table.num_frames == len(ds)
    edges = set()
    for lo, hi in zip(meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"], strict=True):
        edges |= {*range(lo, lo + 5), *range(hi - 3, hi), (lo + hi) // 2}  # the padded frames and one inside
    items = [ds[i] for i in sorted(edges)]
    index = torch.tensor([int(it["index"]) for it in items])
    windows, pad = gather_windows(table, index, offsets)
    for k in KEYS:
        expected = torch.stack([it[k] for it in items])
        assert torch.equal(windows[k], expected), k
        assert torch.equal(pad, torch.stack([it[f"{k}_is_pad"] for it in items])), k
    # both edges are exercised: padding before the start and after the end of episodes
    assert pad[:, 0].any() and pad[:, -1].any() and not pad[:, 4].any()


def _preprocessor_and_dataset(kind: str, root, loading: str, **kw):
    register_third_party_plugins()
    meta = LeRobotDatasetMetadata(REPO, root=root)
    cfg = PreTrainedConfig.get_choice_class(kind)(
        device="cpu", push_to_hub=False, window_loading=loading, context_length=6, **kw
    )
    make_policy(cfg, ds_meta=meta)  # as lerobot-train: it leaves the dataset on the config for the processors
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    ds = LeRobotDataset(
        REPO, root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta), video_backend="pyav"
    )
    return pre, ds


@pytest.mark.parametrize("chunk_size", [1, 3])
def test_memory_batches_equal_delta_timestamps_batches_after_the_preprocessor(
    annotated_dataset_root, chunk_size
):
    """Action chunks reach past the current frame: their windows (and the padding at the episode's
    end) are LeRobot's too."""
    kw = {"skill_source": "annotations", "chunk_size": chunk_size}
    fast_pre, fast_ds = _preprocessor_and_dataset("lisa", annotated_dataset_root, "memory", **kw)
    slow_pre, slow_ds = _preprocessor_and_dataset("lisa", annotated_dataset_root, "delta_timestamps", **kw)
    assert fast_ds[0]["observation.state"].ndim == 1  # the dataset yields the current frame only
    meta = fast_ds.meta
    starts = list(meta.episodes["dataset_from_index"])
    ends = [int(e) - 1 for e in meta.episodes["dataset_to_index"]]
    # padded frames at both edges and others
    idx = sorted({*starts, *(s + 1 for s in starts), *ends, *range(2, len(fast_ds), 7)})
    fast = fast_pre(lerobot_collate_fn([fast_ds[i] for i in idx]))
    slow = slow_pre(lerobot_collate_fn([slow_ds[i] for i in idx]))
    for k in [*KEYS, *(f"{k}_is_pad" for k in KEYS)]:
        assert torch.equal(fast[k], slow[k]), k
    assert fast["action"].shape[1] == fast["observation.state"].shape[1] + chunk_size - 1
    assert torch.equal(fast["skill_index"], slow["skill_index"])


def test_another_datasets_frames_are_refused(annotated_dataset_root):
    meta = LeRobotDatasetMetadata(REPO, root=annotated_dataset_root)
    step = HistoryWindowStep.from_dataset(meta, KEYS, [-2, -1, 0])
    ds = LeRobotDataset(REPO, root=annotated_dataset_root, video_backend="pyav")
    batch = lerobot_collate_fn([ds[i] for i in range(4)])
    out = transition_to_batch(step(batch_to_transition(batch)))
    assert out["action"].shape == (4, 3, batch["action"].shape[-1])
    assert out["action_is_pad"][:3].tolist() == [[True, True, False], [True, False, False], [False] * 3]
    batch["observation.state"] = batch["observation.state"] + 1.0  # not the frames the table holds
    with pytest.raises(WindowTableError, match="window_loading=delta_timestamps"):
        step(batch_to_transition(batch))
