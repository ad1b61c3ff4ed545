"""Roll out a trained LeRobot checkpoint (lcbc / lisa, from ``lerobot-train``) on Playtable under
CALVIN's long-horizon protocol.

Loading is LeRobot's own path, the one ``lerobot-eval`` takes: the plugins are registered
(``register_third_party_plugins``), the config class comes from ``config.json``'s ``type``, the
policy from its class's ``from_pretrained`` and the pre/post-processors from
``make_pre_post_processors(pretrained_path=...)`` (the saved normalisation statistics and, for
LISA with annotations, its saved lookup step).

Batched: one policy drives every vector-env slot with ONE forward per step
(``BatchedPolicyAdapter``); slots restart independently (a new chain, or in "subtask" mode a new
subtask) through the policies' ``reset_rows``. The per-slot alternative (``SlotPolicies``: one
policy instance per slot, each called with a batch of one, each loaded from the checkpoint rather
than deep-copied, since the policies share a lock-guarded text-embedding cache) is kept as the
reference the batched rollout is tested against, and for policies that cannot restart one row.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from kisa_lerobot.cli import UserError
from kisa_lerobot.sim.playtable.chain_files import load_chains, save_chains  # noqa: F401 (also importable from here)
from kisa_lerobot.sim.playtable.chain_policies import BatchedPolicyAdapter, LeRobotPolicyAdapter
from kisa_lerobot.sim.playtable.state import ACTION_DIM, SymbolicState

INSTRUCTION_MODES = ("chain", "subtask")
Chain = tuple[SymbolicState, list[str]]


class CheckpointNotFoundError(UserError, FileNotFoundError):
    """The folder is not a LeRobot ``pretrained_model`` directory."""


def resolve_pretrained_dir(checkpoint_dir: str | Path) -> Path:
    """Accept a ``pretrained_model`` folder, a checkpoint step folder or a lerobot-train output dir."""
    path = Path(checkpoint_dir).expanduser()
    for candidate in (path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate.resolve()
    raise CheckpointNotFoundError(
        f"No LeRobot checkpoint under {path}: expected config.json + model.safetensors in it, in "
        "pretrained_model/ or in checkpoints/last/pretrained_model/ (what lerobot-train --output_dir writes)."
    )


def load_pretrained(checkpoint_dir: str | Path, device: str = "cpu"):
    """(policy, preprocessor, postprocessor) from a LeRobot ``pretrained_model`` folder."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    path = resolve_pretrained_dir(checkpoint_dir)
    register_third_party_plugins()
    kind = json.loads((path / "config.json").read_text(encoding="utf-8")).get("type")
    if kind not in PreTrainedConfig.get_known_choices():
        raise ValueError(
            f"Checkpoint {path} is of policy type {kind!r}, which no installed plugin registers; install the "
            "workspace (uv sync) so lerobot_policy_lcbc / lerobot_policy_lisa are importable."
        )
    cfg = PreTrainedConfig.from_pretrained(path)
    cfg.device = device
    policy = get_policy_class(kind).from_pretrained(path, config=cfg)
    policy.to(device).eval()
    pre, post = make_pre_post_processors(
        cfg,
        pretrained_path=str(path),
        preprocessor_overrides={"device_processor": {"device": device}},
    )
    return policy, pre, post


class SlotPolicies(LeRobotPolicyAdapter):
    """``LeRobotPolicyAdapter`` over given per-slot policy instances (one per vector-env slot)."""

    def __init__(self, policies: Sequence, preprocessor=None, postprocessor=None):
        if not policies:
            raise ValueError("SlotPolicies needs one policy per vector-env slot, got none.")
        for p in policies:
            p.eval()
        self.policies = list(policies)
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor

    def act(self, obs: dict[str, Any], instructions: list[str]):
        """Actions for the slots that run a chain; a parked slot (the evaluator passes it an empty
        instruction once the chain queue is empty) gets a zero action without calling its policy,
        whose instruction check would otherwise stop the evaluation as soon as the slots finish at
        different times (i.e. as soon as some policy succeeds at something)."""
        import numpy as np

        live = [i for i, text in enumerate(instructions) if text]
        if len(live) == len(instructions):
            return super().act(obs, instructions)
        actions = np.zeros((len(instructions), ACTION_DIM), dtype=np.float32)
        if live:
            sub = SlotPolicies([self.policies[i] for i in live], self.preprocessor, self.postprocessor)
            actions[live] = sub.act(_rows(obs, live), [instructions[i] for i in live])
        return actions


def _rows(obs: Any, rows: list[int]) -> Any:
    """The given rows of a (possibly nested) batched observation."""
    if isinstance(obs, dict):
        return {k: _rows(v, rows) for k, v in obs.items()}
    return obs[rows]


class CheckpointChainPolicy(BatchedPolicyAdapter):
    """A LeRobot checkpoint driving every slot of the vector env, one batched forward per step."""

    def __init__(self, checkpoint_dir: str | Path, device: str = "cpu"):
        policy, pre, post = load_pretrained(checkpoint_dir, device)
        super().__init__(policy, pre, post)
        self.policy_type = policy.name


class CheckpointSlotPolicies(SlotPolicies):
    """One freshly loaded policy per slot from a LeRobot checkpoint, sharing its processors (the
    unbatched reference: one forward per slot and step)."""

    def __init__(self, checkpoint_dir: str | Path, num_envs: int, device: str = "cpu"):
        policy, pre, post = load_pretrained(checkpoint_dir, device)
        others = [load_pretrained(checkpoint_dir, device)[0] for _ in range(num_envs - 1)]
        super().__init__([policy, *others], pre, post)
        self.policy_type = policy.name


def untrained_policy(policy_type: str, device: str = "cpu", **config_kwargs):
    """An lcbc / lisa policy with random weights and Playtable's state / action features and no
    processors (no dataset statistics exist for it): for timing and smoke tests only."""
    from lerobot.configs import FeatureType, PolicyFeature, PreTrainedConfig
    from lerobot.policies.factory import get_policy_class
    from lerobot.utils.import_utils import register_third_party_plugins

    from kisa_lerobot.sim.playtable.state import ACTION_DIM, ROBOT_OBS_DIM, SCENE_OBS_DIM

    register_third_party_plugins()
    cfg = PreTrainedConfig.get_choice_class(policy_type)(device=device, push_to_hub=False, **config_kwargs)
    cfg.input_features = {
        "observation.state": PolicyFeature(FeatureType.STATE, (ROBOT_OBS_DIM,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (SCENE_OBS_DIM,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return get_policy_class(policy_type)(cfg).to(device).eval()


def rollout_checkpoint(
    checkpoint_dir: str | Path,
    num_chains: int = 100,
    seed: int = 0,
    instruction_mode: str = "chain",
    num_envs: int = 2,
    chains: Sequence[Chain] | None = None,
    chain_length: int = 5,
    device: str = "cpu",
    use_async: bool = True,
    output: str | Path | None = None,
    progress: bool = True,
    batched: bool = True,
):
    """CALVIN's protocol for a trained lcbc / lisa checkpoint -> ``EvalResult`` (success at 1..5,
    average length, per-task success; ``.to_json()``).

    Chains are ``sample_chains(num_chains, seed, chain_length)`` unless ``chains`` is given (then
    ``num_chains`` must be its length or 0); chain ``i`` runs with env seed ``seed + i``, so two
    checkpoints evaluated with the same arguments face exactly the same chains and start poses.
    The policies are state-based, so the env does not render (same physics, no camera cost).
    ``batched``: one policy forward per step for all ``num_envs`` slots (False: one per slot).
    """
    from kisa_lerobot.sim.playtable.chains import sample_chains

    if instruction_mode not in INSTRUCTION_MODES:
        raise ValueError(f"instruction_mode must be one of {INSTRUCTION_MODES}, got {instruction_mode!r}.")
    if chains is None:
        if num_chains < 1:
            raise ValueError(f"num_chains must be >= 1, got {num_chains}.")
        chains = sample_chains(num_chains, seed, chain_length)
    elif num_chains and num_chains != len(chains):
        raise ValueError(f"num_chains={num_chains} but {len(chains)} chains were given; pass num_chains=0.")
    num_envs = max(1, min(num_envs, len(chains)))
    vec = make_rollout_env(num_envs, len(chains[0][1]), instruction_mode, use_async)
    try:
        result = evaluate_checkpoint(checkpoint_dir, vec, chains, seed, device, progress, batched)
    finally:
        vec.close()
    if output is not None:
        result.to_json(output)
    return result


def make_rollout_env(
    num_envs: int,
    chain_length: int = 5,
    instruction_mode: str = "chain",
    use_async: bool = True,
    phrasing: str = "eval",
):
    """The vector env the rollouts run in (no rendering: the policies are state-based; ``phrasing``: the
    instructions' wording, "eval" held out or "train"). Build it once
    and pass it to ``evaluate_checkpoint`` for many checkpoints: starting worker processes costs seconds."""
    from kisa_lerobot.sim.playtable.evaluation import make_vec_env

    if instruction_mode not in INSTRUCTION_MODES:
        raise ValueError(f"instruction_mode must be one of {INSTRUCTION_MODES}, got {instruction_mode!r}.")
    return make_vec_env(
        num_envs,
        use_async,
        {"render": False},
        chain_length,
        instruction_mode=instruction_mode,
        phrasing=phrasing,
    )


def evaluate_checkpoint(
    checkpoint_dir: str | Path,
    vec,
    chains: Sequence[Chain],
    seed: int = 0,
    device: str = "cpu",
    progress: bool = True,
    batched: bool = True,
):
    """One checkpoint on ``chains`` in an existing vector env (from ``make_rollout_env``); ``batched``:
    one policy forward per step for every slot (False: the per-slot reference)."""
    from kisa_lerobot.sim.playtable.evaluation import evaluate

    policy = (
        CheckpointChainPolicy(checkpoint_dir, device)
        if batched
        else CheckpointSlotPolicies(checkpoint_dir, vec.num_envs, device)
    )
    return evaluate(policy, vec, list(chains), seed=seed, progress=progress)
