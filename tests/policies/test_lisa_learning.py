"""LISA's two learning claims on toy problems: VQ skill discovery does not collapse to one code,
and the high-level skill predictor learns instruction + history -> skill.

Both use the real policy ``forward`` / ``get_optim_params`` and Adam; the skill predictor's lr is
raised from the paper's 1e-5 (tuned for long runs at batch 128) so that a few seconds suffice.
"""

from __future__ import annotations

import torch
from lerobot_policy_lisa import LISAConfig, LISAPolicy
from policy_toys import (
    PAPER_TRAINING,
    chain_accuracy,
    chain_batch,
    chain_policy,
    features_config,
    instruction_batch,
    train_toy,
    window,
)


def test_vq_uses_several_codes_for_distinct_behaviours(tmp_path):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    # one frame of context: the behaviour must come from the code (an action history would reveal it)
    cfg = features_config(
        LISAConfig(
            device="cpu",
            context_length=1,
            horizon=1,
            skill_predictor_lr=1e-4,
            instruction_view="tokens",  # the test reads the skill predictor over the instruction's tokens
            **PAPER_TRAINING,
        )
    )
    policy = LISAPolicy(cfg)
    infos = train_toy(policy, lambda: instruction_batch(32, window(policy), g)[0], steps=120)
    assert infos[-1]["bc_loss"] < 0.5 * infos[0]["bc_loss"], (infos[0], infos[-1])

    policy.eval()
    batch, kind = instruction_batch(256, 1, g)
    states = torch.cat([batch["observation.state"], batch["observation.environment_state"]], -1)
    text, mask = policy.text.tokens(batch["task"])
    with torch.no_grad():
        out = policy.skill_predictor(text, mask, states, torch.ones(256, 1, dtype=torch.bool))[:, -1]
        _, codes, _ = policy.vq(out[:, None])
    codes = codes.reshape(-1)
    assert torch.unique(codes).numel() > 1, "VQ collapsed to a single code"
    majority = [int(torch.mode(codes[kind == k]).values) for k in range(4)]
    purity = sum(int((codes[kind == k] == majority[k]).sum()) for k in range(4)) / len(codes)
    assert len(set(majority)) >= 3, f"behaviours share codes: majority code per behaviour {majority}"
    assert purity > 0.8, purity

    # the learned codebook (EMA buffers, k-means "initted" flag) survives save_pretrained / from_pretrained
    policy.save_pretrained(tmp_path)
    reloaded = LISAPolicy.from_pretrained(tmp_path)
    with torch.no_grad():
        out2 = reloaded.skill_predictor(text, mask, states, torch.ones(256, 1, dtype=torch.bool))[:, -1]
        _, codes2, _ = reloaded.vq(out2[:, None])
    assert torch.equal(codes2.reshape(-1), codes)


def test_skill_predictor_learns_instruction_and_history_to_skill():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    policy = chain_policy()
    infos = train_toy(policy, lambda: chain_batch(32, window(policy), g)[0], steps=80)
    assert infos[-1]["skill_ce"] < infos[0]["skill_ce"]
    accuracy = chain_accuracy(policy, g)
    assert accuracy >= 0.9, accuracy
