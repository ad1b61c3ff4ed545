"""Near-constant dataset features are normalised with a floored std, through LeRobot's processors."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.import_utils import register_third_party_plugins

from kisa_lerobot.policy_common.stats import floor_std

ANNOTATED_REPO = "local/policy_annotated"


def test_floor_std_raises_only_the_small_stds():
    stats = {
        "a": {"mean": [0.0, 1.0], "std": [1e-9, 0.5]},
        "b": {"mean": torch.zeros(2), "std": torch.tensor([0.002, 3.0])},
        "c": {"min": [0.0], "max": [1.0]},
    }
    out = floor_std(stats, 0.01)
    np.testing.assert_allclose(out["a"]["std"], [0.01, 0.5])
    torch.testing.assert_close(out["b"]["std"], torch.tensor([0.01, 3.0]))
    assert out["c"] == stats["c"] and stats["a"]["std"] == [1e-9, 0.5]  # the input is not modified
    assert floor_std(stats, 0.0) is stats and floor_std(None, 0.01) is None


@pytest.mark.parametrize("policy_type", ["lcbc", "lisa"])
def test_a_constant_state_dim_stays_in_range_and_survives_reload(
    policy_type, annotated_dataset_root, tmp_path
):
    register_third_party_plugins()
    meta = LeRobotDatasetMetadata(ANNOTATED_REPO, root=annotated_dataset_root)
    assert float(np.asarray(meta.stats["observation.state"]["std"])[3]) < 1e-6  # constant in the demos

    def normalised_dim3(pre) -> float:
        state = torch.zeros(1, 8)
        state[0, 3] = 1e-3 + float(np.asarray(meta.stats["observation.state"]["mean"])[3])  # a 1 mrad drift
        obs = {"observation.state": state, "observation.environment_state": torch.zeros(1, 24), "task": ["x"]}
        return float(pre(obs)["observation.state"][0, 3])

    cfg = PreTrainedConfig.get_choice_class(policy_type)(device="cpu", push_to_hub=False)
    make_policy(cfg, ds_meta=meta)  # fills the config's features, as lerobot-train does
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    assert normalised_dim3(pre) == pytest.approx(1e-3 / cfg.normalization_min_std, rel=1e-3)
    pre.save_pretrained(tmp_path)
    post.save_pretrained(tmp_path)
    pre2, _ = make_pre_post_processors(cfg, pretrained_path=str(tmp_path))
    assert normalised_dim3(pre2) == pytest.approx(normalised_dim3(pre))

    plain = PreTrainedConfig.get_choice_class(policy_type)(
        device="cpu", push_to_hub=False, normalization_min_std=0.0
    )
    make_policy(plain, ds_meta=meta)
    assert normalised_dim3(make_pre_post_processors(plain, dataset_stats=meta.stats)[0]) > 1e3
