"""Synthetic batches for the LISA learning tests (no dataset needed: the behaviours are defined here).

Shapes match Playtable (state 8, scene 24, action 7). Batches are the post-preprocessor format
``forward`` receives: windows [B, T, D], ``task`` as list[str], ``timestamp`` for the decision phase.
"""

from __future__ import annotations

import torch
from lerobot.configs import FeatureType, PolicyFeature
from tqdm import tqdm

PAPER_TRAINING = dict(optimizer_lr=1e-4, dropout=0.1, action_history=True, subtask_instruction_prob=0.0)
"""The paper's settings, at which the toys' figures were measured (not the policies' defaults); the toys'
hand-made batches carry no skill segments, and their skill predictor reads the chain instruction only."""

INSTRUCTIONS = ("open the drawer", "push the red block to the left", "turn on the led", "lift the blue block")


def features_config(config):
    config.input_features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (24,)),
    }
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    return config


def behaviour_actions(kind: torch.Tensor, t: int, g: torch.Generator) -> torch.Tensor:
    """Behaviour k moves along its own axis (k % 3) with sign and gripper set by k: 4 distinct actions."""
    b = kind.shape[0]
    act = torch.zeros(b, t, 7)
    axis = kind % 3
    sign = torch.where(kind < 3, 1.0, -1.0)
    act[torch.arange(b), :, axis] = sign[:, None]
    act[..., :3] += 0.05 * torch.randn(b, t, 3, generator=g)
    act[..., 6] = torch.where(kind % 2 == 0, 1.0, -1.0)[:, None]
    return act


def instruction_batch(b: int, t: int, g: torch.Generator) -> tuple[dict, torch.Tensor]:
    """The instruction alone decides the behaviour; states are noise (VQ toy)."""
    kind = torch.randint(0, len(INSTRUCTIONS), (b,), generator=g)
    batch = {
        "observation.state": 0.3 * torch.randn(b, t, 8, generator=g),
        "observation.environment_state": 0.3 * torch.randn(b, t, 24, generator=g),
        "action": behaviour_actions(kind, t, g),
        "task": [INSTRUCTIONS[i] for i in kind],
    }
    return batch, kind


CHAINS = ((0, 1), (1, 2), (2, 3), (3, 0))
"""Four two-step chains: each skill is first in one chain and second in another."""


def chain_batch(b: int, t: int, g: torch.Generator, chains=None) -> tuple[dict, torch.Tensor]:
    """Instruction "A, then B" from ``CHAINS``; state[0] is +1 until the first subtask is done, then -1
    (like a drawer-open flag). Current skill = A before the switch, B after: neither the instruction
    nor the state alone decides it (skill predictor toy). The switch may fall inside the window.
    ``chains``: (first, second) instruction pairs to draw from (default ``CHAINS``)."""
    chains = CHAINS if chains is None else chains
    chain = torch.randint(0, len(chains), (b,), generator=g)
    first = torch.tensor([chains[c][0] for c in chain])
    second = torch.tensor([chains[c][1] for c in chain])
    switch = torch.randint(0, 2 * t, (b,), generator=g)  # window position where the flag flips (>= t: later)
    done = torch.arange(t)[None] >= switch[:, None]  # [B, T]
    skill = torch.where(done, second[:, None], first[:, None])
    state = 0.1 * torch.randn(b, t, 8, generator=g)
    state[..., 0] = torch.where(done, -1.0, 1.0)
    batch = {
        "observation.state": state,
        "observation.environment_state": 0.1 * torch.randn(b, t, 24, generator=g),
        "action": behaviour_actions(skill[:, -1], t, g),
        "task": [
            f"{INSTRUCTIONS[i]}, then {INSTRUCTIONS[j]}"
            for i, j in zip(first.tolist(), second.tolist(), strict=True)
        ],
        "skill_index": skill,
        "timestamp": torch.zeros(b),  # frame 0 mod H: the decision is at the last window position
    }
    return batch, skill[:, -1]


def window(policy) -> int:
    """Frames of the policy's training window (LISA's reaches back to its skill decisions' context)."""
    return len(policy.config.window_offsets)


def train_toy(policy, make_batch, steps: int) -> list[dict]:
    """``steps`` Adam steps of the policy's own ``forward`` on ``make_batch()``; the per-step infos."""
    opt = torch.optim.Adam(policy.get_optim_params())
    policy.train()
    infos = []
    for _ in tqdm(range(steps), desc="toy training", leave=False):
        loss, info = policy(make_batch())
        opt.zero_grad()
        loss.backward()
        opt.step()
        infos.append(info)
    return infos


def chain_policy(instruction_view: str = "tokens"):
    """A LISA (annotations) policy sized for ``chain_batch``: 4 skills, a 4-frame window."""
    from lerobot_policy_lisa import LISAConfig, LISAPolicy

    cfg = LISAConfig(
        device="cpu",
        skill_source="annotations",
        num_skills=4,
        context_length=4,
        fps=15.0,
        skill_predictor_lr=3e-3,
        instruction_view=instruction_view,
        **PAPER_TRAINING,
    )
    return LISAPolicy(features_config(cfg))


def chain_accuracy(policy, g: torch.Generator, chains=None, n: int = 512) -> float:
    """Fraction of ``n`` fresh ``chain_batch`` windows whose current skill ``choose_skills`` names."""
    policy.eval()
    batch, target = chain_batch(n, 4, g, chains)
    states = torch.cat([batch["observation.state"], batch["observation.environment_state"]], -1)
    chosen = policy.choose_skills(batch["task"], states, torch.ones(n, 4, dtype=torch.bool))
    return float((chosen == target).float().mean())
