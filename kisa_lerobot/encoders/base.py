"""The one small interface every frozen backbone sits behind.

KISA only ever needs two things from a backbone: a fixed-size feature per video frame
(`encode_frames`) and a fixed-size feature per skill text (`encode_texts`). Everything
downstream (cache, temporal module, baselines) depends on these two calls plus two
attributes: `dim`, and `name`, a stable id that includes the weights' identity and the input
size so that cached embeddings and checkpoints from a different backbone are never mixed up.

The base classes own the parts that must be identical for every backbone: input validation,
batching, `torch.no_grad`, eval mode, frozen parameters and the non-finite check.
"""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from kisa_lerobot.cli import UserError


class NonFiniteEmbeddingError(UserError, ValueError):
    """Raised when a backbone returns NaN or Inf features (corrupt weights or input)."""


def freeze(module: nn.Module) -> nn.Module:
    """Put `module` in eval mode with gradients off: the backbones are frozen by design."""
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def check_finite(x: torch.Tensor, what: str) -> torch.Tensor:
    """Raise a clear error when `x` holds NaN/Inf, instead of letting them poison training."""
    if not torch.isfinite(x).all():
        bad = int((~torch.isfinite(x)).any(dim=-1).sum()) if x.ndim > 1 else int((~torch.isfinite(x)).sum())
        raise NonFiniteEmbeddingError(
            f"{what}: {bad} of {x.shape[0]} embeddings contain NaN or Inf. "
            "Check the weights file (is it the right model?) and the input frames."
        )
    return x


def file_digest(path: str | Path, n_hex: int = 12) -> str:
    """Short sha256 of a weights file (or of every file in a directory) for encoder names."""
    path = Path(path)
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode())
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 22), b""):
                h.update(chunk)
    return h.hexdigest()[:n_hex]


def resize_frames(
    x: torch.Tensor, size: int, *, center_crop: bool = False, mode: str = "bilinear"
) -> torch.Tensor:
    """Resize float frames [B,3,H,W] to a square `size` (antialiased).

    `center_crop=False` squashes the whole frame into the square (keeps every pixel of a robot
    scene); `center_crop=True` follows the torchvision `Resize(size*256/224) + CenterCrop(size)`
    recipe that R3M / VIP / LIV / CLIP were trained with.
    """
    if not center_crop:
        if x.shape[-2:] == (size, size):
            return x
        return F.interpolate(x, size=(size, size), mode=mode, antialias=True, align_corners=False)
    h, w = x.shape[-2:]
    short = round(size * 256 / 224)
    scale = short / min(h, w)
    nh, nw = max(size, round(h * scale)), max(size, round(w * scale))
    x = F.interpolate(x, size=(nh, nw), mode=mode, antialias=True, align_corners=False)
    top, left = (nh - size) // 2, (nw - size) // 2
    return x[..., top : top + size, left : left + size]


def normalized_pixels(
    frames: torch.Tensor,
    size: int,
    mean: tuple[float, float, float],
    std: tuple[float, float, float],
    *,
    center_crop: bool = False,
    mode: str = "bilinear",
) -> torch.Tensor:
    """uint8 [B,H,W,3] -> float [B,3,size,size] scaled to [0,1], resized, then per-channel
    normalised: the input recipe shared by the ImageNet-ResNet and CLIP-family backbones."""
    x = frames.permute(0, 3, 1, 2).float() / 255.0
    x = resize_frames(x, size, center_crop=center_crop, mode=mode)
    m = torch.tensor(mean, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    s = torch.tensor(std, device=x.device, dtype=x.dtype).view(1, 3, 1, 1)
    return (x - m) / s


class VisionEncoder(ABC):
    """Frozen image backbone: uint8 frames [T,H,W,3] -> float32 features [T, dim]."""

    name: str
    dim: int
    image_size: int
    device: torch.device

    @abstractmethod
    def _encode_batch(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 tensor [B,H,W,3] already on `self.device` -> float features [B, dim]."""

    def encode_frames(self, frames: np.ndarray, batch_size: int = 64) -> torch.Tensor:
        """Encode every frame; returns a CPU float32 tensor [T, dim] (no grad)."""
        if not isinstance(frames, np.ndarray):
            raise TypeError(f"encode_frames expects a numpy array, got {type(frames).__name__}")
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(
                f"encode_frames expects uint8 frames shaped [T,H,W,3]; got dtype={frames.dtype}, "
                f"shape={frames.shape}. Convert channel-first or float frames before encoding."
            )
        if frames.shape[0] == 0:
            raise ValueError("encode_frames got 0 frames: an empty episode cannot be encoded.")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        out = []
        with torch.no_grad():
            for start in range(0, frames.shape[0], batch_size):
                batch = torch.from_numpy(np.ascontiguousarray(frames[start : start + batch_size]))
                feats = self._encode_batch(batch.to(self.device))
                out.append(feats.float().cpu())
        return check_finite(torch.cat(out), f"vision encoder {self.name}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"


class TextEncoder(ABC):
    """Frozen text backbone: list of strings -> float32 features [N, dim]."""

    name: str
    dim: int
    device: torch.device

    @abstractmethod
    def _encode_batch(self, texts: list[str]) -> torch.Tensor:
        """Strings -> float features [N, dim]."""

    def encode_texts(self, texts: list[str], batch_size: int = 256) -> torch.Tensor:
        """Encode every text; returns a CPU float32 tensor [N, dim] (no grad)."""
        if isinstance(texts, str):
            raise TypeError("encode_texts expects a list of strings, got a single str; wrap it in a list.")
        texts = list(texts)
        if not texts:
            raise ValueError("encode_texts got an empty list: there is nothing to encode.")
        bad = [t for t in texts if not isinstance(t, str) or not t.strip()]
        if bad:
            raise ValueError(f"encode_texts needs non-empty strings; got {bad[:3]!r}")
        out = []
        with torch.no_grad():
            for start in range(0, len(texts), batch_size):
                out.append(self._encode_batch(texts[start : start + batch_size]).float().cpu())
        return check_finite(torch.cat(out), f"text encoder {self.name}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"
