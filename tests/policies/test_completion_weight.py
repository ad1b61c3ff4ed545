"""LISA's completion weighting (``--policy.completion_weight``): the samples in the last frames of an
annotated skill segment, the ones that finish a subtask, weigh more in the behaviour-cloning loss."""

from __future__ import annotations

import pytest
import torch
from lerobot.utils.collate import lerobot_collate_fn
from test_subtask_instruction_view import _lisa

from kisa_lerobot.data import read_annotations
from kisa_lerobot.policy_common.annotations import SKILL_FRAMES_LEFT, frames_to_run_end, segment_table


def test_frames_left_count_to_the_end_of_each_run_within_its_episode():
    skills = torch.tensor([3, 3, 1, 1, 4, 4, 4, 2, 2, 2])
    episode_from = torch.tensor([0, 0, 0, 0, 4, 4, 4, 4, 4, 9])  # episodes of 4, 5 and 1 frames
    assert frames_to_run_end(skills, episode_from).tolist() == [1, 0, 1, 0, 2, 1, 0, 1, 0, 0]
    # an empty table (a policy built before any annotated dataset is read) has no runs
    empty = torch.zeros(0, dtype=torch.long)
    assert frames_to_run_end(empty, empty).tolist() == []
    assert [t.tolist() for t in segment_table(empty, empty)] == [[], []]


def test_the_lookup_step_counts_frames_to_each_annotated_keyframe(annotated_dataset_root):
    _, pre, ds, meta = _lisa(annotated_dataset_root)
    batch = pre(lerobot_collate_fn([ds[i] for i in range(len(ds))]))
    for e, ann in read_annotations(ds).items():
        lo = int(meta.episodes["dataset_from_index"][e])
        for seg in ann.segments:
            got = batch[SKILL_FRAMES_LEFT][lo + seg.start : lo + seg.end + 1].tolist()
            assert got == list(range(seg.length - 1, -1, -1)), (e, seg)


def test_completion_frames_weigh_more_and_the_batch_keeps_mean_weight_one(annotated_dataset_root):
    plain, pre, ds, _ = _lisa(annotated_dataset_root)
    weighted, *_ = _lisa(annotated_dataset_root, completion_weight=3.0, completion_frames=2)
    weighted.load_state_dict(plain.state_dict())
    batch = pre(lerobot_collate_fn([ds[i] for i in range(len(ds))]))
    near = batch[SKILL_FRAMES_LEFT] < 2
    assert 0 < int(near.sum()) < len(ds)
    plain.train(), weighted.train()
    torch.manual_seed(0)
    base, info = plain(batch, reduction="none")
    torch.manual_seed(0)  # the same random subtask views in both
    got, winfo = weighted(batch, reduction="none")
    assert winfo["skill_ce"] == pytest.approx(info["skill_ce"])  # only the bc part is weighted
    w = 1.0 + 3.0 * near.float()
    scale = w / w.mean() - 1.0  # per sample: weighted bc - bc = bc * scale
    bc = (got - base) / scale
    assert (bc >= 0).all() and float(bc.mean()) == pytest.approx(info["bc_loss"], rel=1e-4)
    assert ((got - base)[near] > 0).all() and ((got - base)[~near] <= 0).all()
    plain.eval(), weighted.eval()  # no weighting outside training
    assert torch.allclose(weighted(batch, reduction="none")[0], plain(batch, reduction="none")[0])


def test_completion_weight_needs_annotated_skills():
    from lerobot_policy_lisa import LISAConfig

    with pytest.raises(ValueError, match="skill_source=annotations"):
        LISAConfig(device="cpu", skill_source="vq", completion_weight=1.0)
    with pytest.raises(ValueError, match="completion_frames >= 1"):
        LISAConfig(device="cpu", skill_source="annotations", completion_frames=0)
