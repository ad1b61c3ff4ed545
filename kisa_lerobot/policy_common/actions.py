"""What LCBC and LISA predict and execute: action chunks, an optional open / closed gripper.

Every state predicts a chunk of ``k`` actions (its own and the next ``k - 1``; ``k = 1`` is one action
per state). ``ActionHead`` owns what is specific to the action space: the behaviour-cloning loss
(mean squared error in normalised units; with ``binary_gripper`` the last dimension is a logit under
binary cross-entropy instead) and the decoding of the model's output into normalised actions (the
logit becomes the data's open or closed value, so the postprocessor's unnormalisation gives exactly
what the demonstrations sent).

At rollout ``ChunkExecutor`` turns the chunk predicted at each step into the action executed, per
environment row: the chunk's first action, the next one of a queue of ``n_action_steps``, or the
temporal ensemble of every chunk predicted for this step (LeRobot's own ``ACTTemporalEnsembler``,
one per row, so rows restart independently, as the batched evaluator and CALVIN's subtask mode need).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


def _level(stats: dict[str, Any], key: str, dim: int) -> float:
    return float(torch.as_tensor(stats[key], dtype=torch.float64).reshape(-1)[dim])


class ActionHead(nn.Module):
    """Loss and decoding of the action output [..., k, A]; ``gripper_levels`` (normalised closed and open
    values of the last dimension) are a buffer, so a checkpoint carries them."""

    def __init__(self, config, dataset_stats: dict | None = None):
        super().__init__()
        self.binary_gripper = bool(config.binary_gripper)
        if self.binary_gripper:
            self.register_buffer("gripper_levels", torch.tensor([-1.0, 1.0]))
            if dataset_stats is not None and "action" in dataset_stats:
                self.gripper_levels.copy_(
                    gripper_levels(dataset_stats["action"], config.normalization_min_std)
                )

    def loss(self, pred: torch.Tensor, targets: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Per-sample loss [B] over the ``mask`` [B, T, k] positions of ``pred`` / ``targets`` [B, T, k, A]."""
        if self.binary_gripper:
            lo, hi = self.gripper_levels
            opened = (targets[..., -1] > (lo + hi) / 2).float()
            err = F.mse_loss(pred[..., :-1], targets[..., :-1], reduction="none").sum(-1)
            err = err + F.binary_cross_entropy_with_logits(pred[..., -1], opened, reduction="none")
            err = err / pred.shape[-1]
        else:
            err = F.mse_loss(pred, targets, reduction="none").mean(-1)
        w = mask.float()
        return (err * w).flatten(1).sum(1) / w.flatten(1).sum(1).clamp(min=1.0)

    def decode(self, pred: torch.Tensor) -> torch.Tensor:
        """Normalised actions from the model's output (the gripper logit -> its closed / open value)."""
        if not self.binary_gripper:
            return pred
        lo, hi = self.gripper_levels
        gripper = torch.where(pred[..., -1:] > 0, hi, lo)
        return torch.cat([pred[..., :-1], gripper], dim=-1)


def gripper_levels(action_stats: dict[str, Any], min_std: float = 0.0) -> torch.Tensor:
    """The last action dimension's min and max in the policy's normalised units (mean / floored std)."""
    dim = -1
    mean, std = _level(action_stats, "mean", dim), max(_level(action_stats, "std", dim), min_std)
    lo, hi = _level(action_stats, "min", dim), _level(action_stats, "max", dim)
    if not hi > lo:
        raise ValueError(
            f"--policy.binary_gripper needs a gripper (the last action dimension) that takes two values; "
            f"the dataset's is constant at {lo}. Drop the flag."
        )
    return torch.tensor([(lo - mean) / std, (hi - mean) / std], dtype=torch.float32)


class ChunkExecutor:
    """The action each env row executes, from the chunk [B, k, A] predicted at every step."""

    def __init__(
        self, chunk_size: int, n_action_steps: int = 1, temporal_ensemble_coeff: float | None = None
    ):
        self.chunk_size = chunk_size
        self.n_action_steps = n_action_steps
        self.coeff = temporal_ensemble_coeff
        self.reset()

    def reset(self) -> None:
        self._rows: list[Any] = []  # per row: its ensembler, or its queue of actions [n, A]

    def restart(self, rows: torch.Tensor) -> None:
        """Forget what rows (bool [B]) had queued or ensembled: their next step starts a new chunk."""
        for i in torch.nonzero(rows).flatten().tolist():
            if i < len(self._rows):
                self._rows[i] = None

    def step(self, chunk: torch.Tensor) -> torch.Tensor:
        """The actions [B, A] to execute now, given this step's predicted chunks."""
        b = chunk.shape[0]
        if len(self._rows) != b:
            self._rows = [None] * b
        if self.coeff is None and self.n_action_steps == 1:
            return chunk[:, 0]
        out = []
        for i in range(b):
            if self.coeff is not None:
                if self._rows[i] is None:
                    from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

                    self._rows[i] = ACTTemporalEnsembler(self.coeff, self.chunk_size)
                out.append(self._rows[i].update(chunk[i : i + 1])[0])
                continue
            if self._rows[i] is None or len(self._rows[i]) == 0:
                self._rows[i] = chunk[i, : self.n_action_steps]
            out.append(self._rows[i][0])
            self._rows[i] = self._rows[i][1:]
        return torch.stack(out)
