"""The policies' cosine-over-the-run lr schedule (``--policy.lr_schedule=cosine``)."""

from __future__ import annotations

import math

import pytest
import torch

from kisa_lerobot.policy_common.config import CosineOverRunSchedulerConfig


def _lrs(config: CosineOverRunSchedulerConfig, steps: int) -> list[list[float]]:
    params = [torch.nn.Parameter(torch.zeros(1)), torch.nn.Parameter(torch.zeros(1))]
    opt = torch.optim.Adam([{"params": [params[0]], "lr": 1e-3}, {"params": [params[1]], "lr": 1e-5}])
    sched = config.build(opt, steps)
    out = []
    for _ in range(steps + 1):
        out.append([g["lr"] for g in opt.param_groups])
        opt.step()
        sched.step()
    return out


def test_cosine_decays_every_group_over_the_run_after_warmup():
    lrs = _lrs(CosineOverRunSchedulerConfig(num_warmup_steps=4, final_ratio=0.1), 24)
    assert lrs[0] == pytest.approx([1e-3 / 5, 1e-5 / 5])  # linear warm-up from 1/(warmup+1)
    assert lrs[4] == pytest.approx([1e-3, 1e-5])  # peak when warm-up ends
    mid = 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5))
    assert lrs[14] == pytest.approx([1e-3 * mid, 1e-5 * mid])  # half way through the decay
    assert lrs[24] == pytest.approx([1e-4, 1e-6])  # final_ratio x the lr at the last step
    decay = [g[0] for g in lrs[4:]]
    assert all(a > b for a, b in zip(decay, decay[1:], strict=False))


def test_policy_configs_offer_constant_and_cosine():
    from lerobot_policy_lcbc import LCBCConfig
    from lerobot_policy_lisa import LISAConfig

    assert LISAConfig(lr_schedule="constant").get_scheduler_preset() is None  # constant lr: the paper
    assert isinstance(LISAConfig().get_scheduler_preset(), CosineOverRunSchedulerConfig)  # the default
    preset = LCBCConfig(lr_schedule="cosine", lr_warmup_steps=3, lr_final_ratio=0.2).get_scheduler_preset()
    assert isinstance(preset, CosineOverRunSchedulerConfig) and preset.type == "cosine_over_run"
    assert (preset.num_warmup_steps, preset.final_ratio) == (3, 0.2)
    with pytest.raises(ValueError, match="lr_schedule"):
        LISAConfig(lr_schedule="linear")
    with pytest.raises(ValueError, match="lr_final_ratio"):
        LCBCConfig(lr_final_ratio=1.5)
