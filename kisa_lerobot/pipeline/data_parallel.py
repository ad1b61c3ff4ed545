"""Data-parallel KISA training under ``accelerate launch`` (several GPUs, or gloo on CPU).

    accelerate launch --multi_gpu --num_processes=4 $(which kisa-train) --dataset_root=... --output_dir=...

Each process holds the whole temporal module. Every step, all processes draw the same
``batch_size x num_processes`` episodes from the shared seeded generator (LeRobot's convention:
``batch_size`` is per process) and process ``r`` takes every ``num_processes``-th of them from the
``r``-th on; after the backward pass the gradients are averaged over the processes (one
all-reduce) before clipping and the AdamW step, so every process keeps identical weights. The
module is not wrapped in ``DistributedDataParallel`` because KISA's loss calls the module's
``forward_with_cache`` and ``extend`` (the history and reversal negatives re-encode prefixes), which
DDP's forward hooks do not see. The random numbers of each process's negatives come from a
generator seeded by (seed, process, step), so a resumed run draws what the uninterrupted one
would have. Validation, peak selection and checkpoints happen on the main process only; the
checkpoint is the single-process format (plus ``num_processes`` in its training info).

Without ``accelerate launch`` (or with one process) none of this is used: ``kisa-train`` runs the
single-process loop unchanged.
"""

from __future__ import annotations

import os
from contextlib import AbstractContextManager, nullcontext

import numpy as np
import torch


class DataParallel:
    """The process group of an ``accelerate launch`` run and the few collectives KISA needs."""

    def __init__(self, accelerator):
        self.accelerator = accelerator
        self.rank = int(accelerator.process_index)
        self.world_size = int(accelerator.num_processes)

    @classmethod
    def from_environment(cls, device: str = "auto") -> DataParallel | None:
        """The group when this process was started by ``accelerate launch`` (or ``torchrun``) with
        more than one process; None otherwise. On a machine without CUDA, or with ``device="cpu"``,
        the processes talk over gloo on the CPU."""
        if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
            return None
        from accelerate import Accelerator

        return cls(Accelerator(cpu=device == "cpu" or not torch.cuda.is_available()))

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def device(self) -> torch.device:
        return self.accelerator.device

    def main_process_first(self) -> AbstractContextManager:
        """Let the main process fill the embedding cache before the others read it."""
        return self.accelerator.main_process_first()

    def barrier(self) -> None:
        self.accelerator.wait_for_everyone()

    def my_picks(self, picks: list[int]) -> list[int]:
        """This process's share of the step's episodes."""
        return picks[self.rank :: self.world_size]

    def step_seed(self, seed: int, step: int, stream: int) -> int:
        """A seed for this process at ``step`` (``stream`` 0: the loss's negatives, 1: dropout)."""
        state = np.random.SeedSequence([seed, self.rank, step, stream]).generate_state(1, dtype=np.uint64)[0]
        return int(state >> np.uint64(1))

    def broadcast_parameters(self, module: torch.nn.Module) -> None:
        """Copy the main process's weights to every process (they start identical by seed anyway)."""
        from accelerate.utils import broadcast

        for p in module.parameters():
            p.data.copy_(broadcast(p.data.contiguous(), from_process=0))

    def main_decides(self, flag: bool) -> bool:
        """The main process's ``flag`` on every process (e.g. early stopping, decided on validation)."""
        from accelerate.utils import broadcast

        t = torch.tensor([int(flag)], dtype=torch.int64, device=self.device)
        return bool(broadcast(t, from_process=0).item())

    def average_gradients(self, module: torch.nn.Module) -> None:
        """Replace each parameter's gradient by its mean over the processes (one flat all-reduce)."""
        params = [p for p in module.parameters() if p.requires_grad]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        flat = self.accelerator.reduce(flat, reduction="mean")
        offset = 0
        for p in params:
            n = p.numel()
            p.grad = flat[offset : offset + n].view_as(p).clone()
            offset += n


def main_first(parallel: DataParallel | None) -> AbstractContextManager:
    return nullcontext() if parallel is None else parallel.main_process_first()
