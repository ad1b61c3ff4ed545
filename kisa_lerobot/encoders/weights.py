"""Safe loading of user-supplied weight files into our backbones.

Only tensors are ever read: .safetensors directly, .pt/.pth/.bin with
`torch.load(weights_only=True)`, which refuses to unpickle arbitrary objects. Published
checkpoints wrap their state dict (e.g. `{"r3m": {"module.convnet.conv1.weight": ...}}`); the
helpers here unwrap that layout and report missing / unexpected keys in words, because a silent
`strict=False` load would leave random weights in a "pretrained" encoder.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import torch
from torch import nn

from kisa_lerobot.cli import UserError


class WeightsMismatchError(UserError, ValueError):
    """The weights file does not fit the architecture it was given for."""


def load_state_dict_file(path: str | Path) -> dict:
    """Tensors from .safetensors, or a dict from .pt/.pth/.bin/.ckpt via `weights_only=True`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {path} does not exist")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path), device="cpu")
    if path.suffix in (".pt", ".pth", ".bin", ".ckpt"):
        try:
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as e:  # a pickle with arbitrary objects is refused on purpose
            raise ValueError(
                f"{path} could not be loaded with torch.load(weights_only=True): {e}. Only plain tensor "
                "state dicts are accepted; re-save it with torch.save(model.state_dict(), ...) or as .safetensors."
            ) from e
        if not isinstance(obj, dict):
            raise ValueError(
                f"{path} holds a {type(obj).__name__}, expected a state dict (a dict of tensors)"
            )
        return obj
    raise ValueError(f"unsupported weights format {path.suffix!r} for {path}: use .safetensors, .pt or .pth")


def unwrap(obj: dict, wrapper_keys: Iterable[str]) -> dict[str, torch.Tensor]:
    """Return `obj[k]` for the first wrapper key present (e.g. "r3m"), else `obj` itself."""
    for k in wrapper_keys:
        if k in obj and isinstance(obj[k], dict):
            obj = obj[k]
            break
    tensors = {k: v for k, v in obj.items() if isinstance(v, torch.Tensor)}
    if not tensors:
        raise WeightsMismatchError(f"no tensors found in the checkpoint (top-level keys: {list(obj)[:8]})")
    return tensors


def strip_prefix(
    state: dict[str, torch.Tensor], prefix: str, ignore_prefixes: Iterable[str] = (), what: str = "checkpoint"
) -> dict[str, torch.Tensor]:
    """Keys under `prefix` with the prefix removed; keys outside it must match `ignore_prefixes`."""
    ignore = tuple(ignore_prefixes)
    out = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
    stray = [k for k in state if not k.startswith(prefix) and not k.startswith(ignore)]
    if not out:
        raise WeightsMismatchError(
            f"{what}: no keys start with {prefix!r}; is this the right file? First keys: {list(state)[:5]}"
        )
    if stray:
        raise WeightsMismatchError(f"{what}: unexpected keys outside {prefix!r}: {stray[:8]}")
    return out


def load_strict(model: nn.Module, state: dict[str, torch.Tensor], what: str) -> nn.Module:
    """`load_state_dict` that names missing / unexpected / mis-shaped keys in one clear error."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [
        f"{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in own
        if k in state and tuple(state[k].shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or shapes:
        raise WeightsMismatchError(
            f"{what} does not fit the architecture: {len(missing)} missing keys {missing[:5]}, "
            f"{len(unexpected)} unexpected keys {unexpected[:5]}, {len(shapes)} shape mismatches {shapes[:3]}"
        )
    model.load_state_dict(state, strict=True)
    return model
