"""The (state, action) history window of LCBC and LISA, in training and at rollout, read one way.

Training samples a window of the last ``T`` frames (and, with action chunks, the actions of the
``k - 1`` frames after it; frames outside the episode are padded and masked): ``training_window``
turns a batch into that window and each state's target chunk. At
rollout the policy sees one frame per call, so ``RolloutHistory`` keeps, per environment row, the
last ``T`` (normalised) states, the actions the policy emitted, optional per-step extras (LISA's
skill), and a step counter, so ``select_action`` feeds the model what training fed it. A row
restarts when the batch size changes, on ``reset()``, or when that row's instruction changes
(the CALVIN protocol issues the next instruction of a chain without resetting the env).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from lerobot.utils.constants import ACTION

from kisa_lerobot.policy_common.features import gather_states, tasks_of


@dataclass
class TrainingWindow:
    """A batch as windows: states [B, T, S], actions [B, T, A] (the one taken at each state: the history
    tokens), ``valid`` [B, T] (the state is a real frame), ``action_valid`` [B, T] (its action too), the
    chunk each state is trained to predict, ``targets`` [B, T, k, A] (its action and the next k - 1),
    with ``target_valid`` [B, T, k] (inside the episode), and one instruction per sample."""

    states: torch.Tensor
    actions: torch.Tensor
    valid: torch.Tensor
    action_valid: torch.Tensor
    targets: torch.Tensor
    target_valid: torch.Tensor
    tasks: list[str]

    def last(self, t: int) -> TrainingWindow:
        """The window's last ``t`` positions (LISA's low level reads fewer frames than its high level)."""
        return TrainingWindow(
            self.states[:, -t:],
            self.actions[:, -t:],
            self.valid[:, -t:],
            self.action_valid[:, -t:],
            self.targets[:, -t:],
            self.target_valid[:, -t:],
            self.tasks,
        )


def training_window(batch: dict, config) -> TrainingWindow:
    """The window of a training batch; a batch of single frames becomes windows of one. The batch's
    actions cover the window's frames and the ``chunk_size - 1`` after it (``action_window_offsets``)."""
    states, valid = gather_states(batch, config)
    if states.ndim == 2:
        states, valid = (
            states[:, None],
            torch.ones(states.shape[0], 1, dtype=torch.bool, device=states.device),
        )
    b, t = states.shape[:2]
    k = getattr(config, "chunk_size", 1)
    actions = batch[ACTION].float()
    if actions.ndim == 2:
        actions = actions[:, None]
    pad = batch.get(ACTION + "_is_pad")
    real = (
        torch.ones(actions.shape[:2], dtype=torch.bool, device=actions.device) if pad is None else ~pad.bool()
    )
    if actions.shape[1] != t + k - 1:
        raise ValueError(
            f"The batch has {actions.shape[1]} actions per sample for a window of {t} states and chunks of {k}: "
            f"it needs {t + k - 1} (the policy's action_window_offsets)."
        )
    targets = actions.unfold(1, k, 1).transpose(-1, -2)  # [B, T, k, A]: position i reads actions i..i+k-1
    target_valid = valid[..., None] & real.unfold(1, k, 1)
    return TrainingWindow(
        states,
        actions[:, :t],
        valid,
        valid & real[:, :t],
        targets,
        target_valid,
        tasks_of(batch, b),
    )


def add_state_noise(window: TrainingWindow, std: float) -> TrainingWindow:
    """The window with N(0, std) noise on its (normalised) states: training's robustness lever."""
    if std <= 0:
        return window
    window.states = window.states + std * torch.randn_like(window.states)
    return window


def current_state(batch: dict, config) -> tuple[torch.Tensor, list[str]]:
    """The rollout's current state [B, S] (the last frame when the batch holds a window) and its
    instructions."""
    state, _ = gather_states(batch, config)
    if state.ndim == 3:
        state = state[:, -1]
    return state, tasks_of(batch, state.shape[0])


class RolloutHistory:
    def __init__(self, context_length: int):
        self.context_length = context_length
        self.reset()

    def reset(self) -> None:
        self.states: torch.Tensor | None = None  # [B, T, S]
        self.actions: torch.Tensor | None = None  # [B, T, A]
        self.valid: torch.Tensor | None = None  # [B, T] bool
        self.steps: torch.Tensor | None = None  # [B] steps taken since the row restarted
        self.tasks: list[str] | None = None
        self.extras: dict[str, torch.Tensor] = {}  # name -> [B, T, ...]
        self._reset_rows: set[int] = set()

    def reset_rows(self, rows) -> None:
        """Restart the given rows at their next ``push`` (forget their history, step count 0)."""
        self._reset_rows.update(int(r) for r in rows)

    def push(self, state: torch.Tensor, tasks: list[str], action_dim: int) -> torch.Tensor:
        """Append the current state [B, S]; returns a bool [B] of rows that just restarted."""
        b = state.shape[0]
        t = self.context_length
        if self.states is None or self.states.shape[0] != b:
            self.states = state.new_zeros(b, t, state.shape[-1])
            self.actions = state.new_zeros(b, t, action_dim)
            self.valid = torch.zeros(b, t, dtype=torch.bool, device=state.device)
            self.steps = torch.zeros(b, dtype=torch.long, device=state.device)
            self.tasks = list(tasks)
            self.extras = {}
            restarted = torch.ones(b, dtype=torch.bool, device=state.device)
        else:
            restarted = torch.tensor(
                [
                    a != c or i in self._reset_rows
                    for i, (a, c) in enumerate(zip(tasks, self.tasks, strict=True))
                ],
                device=state.device,
            )
            self.tasks = list(tasks)
            if restarted.any():
                self.valid[restarted] = False
                self.steps[restarted] = 0
        self._reset_rows.clear()
        self.states = torch.roll(self.states, -1, dims=1)
        self.actions = torch.roll(self.actions, -1, dims=1)
        self.valid = torch.roll(self.valid, -1, dims=1)
        self.states[:, -1] = state
        self.actions[:, -1] = 0.0
        self.valid[:, -1] = True
        for name, value in self.extras.items():
            self.extras[name] = torch.roll(value, -1, dims=1)
        return restarted

    def peek(self, state: torch.Tensor, row: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """Row ``row``'s window (states [1, T, S], valid [1, T]) with ``state`` [1, S] appended, as ``push``
        would make it, without changing the history (a question about the policy must not move it)."""
        t = self.context_length
        if self.states is None:
            states = state.new_zeros(1, t, state.shape[-1])
            valid = torch.zeros(1, t, dtype=torch.bool, device=state.device)
        else:
            states, valid = self.states[row : row + 1], self.valid[row : row + 1]
        states, valid = torch.roll(states, -1, dims=1), torch.roll(valid, -1, dims=1)  # copies
        states[:, -1], valid[:, -1] = state, True
        return states, valid

    def set_extra(self, name: str, value: torch.Tensor) -> None:
        """Store the current step's value [B, ...] of a per-step extra (e.g. the active skill)."""
        b, t = value.shape[0], self.context_length
        if name not in self.extras or self.extras[name].shape[0] != b:
            self.extras[name] = value.new_zeros((b, t, *value.shape[1:]))
        self.extras[name][:, -1] = value

    def record_action(self, action: torch.Tensor) -> None:
        """Store the action [B, A] executed at the current state and advance the step counters."""
        self.actions[:, -1] = action
        self.steps += 1

    def predict(
        self, model, prefix: torch.Tensor, state_condition: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The decision transformer's output at the current state, [B, k, out] (k = its chunk)."""
        pred = model(self.states, self.actions, prefix, self.valid, state_condition=state_condition)
        return pred[:, -1]
