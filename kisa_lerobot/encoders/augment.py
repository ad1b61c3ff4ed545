"""Augmented views of an episode's frames, embedded once and cached beside the plain embeddings.

The vision encoder is frozen, so an augmentation cannot be applied to embeddings on the fly: each
view is the episode's frames re-rendered by seeded photometric and geometric changes, run through
the encoder once and cached under its own key (the encoder's name plus the augmentation's id and
view number), so later epochs, seeds and evaluation runs read it back like any other embedding.

A view keeps one look for the whole episode (one brightness, contrast, saturation and hue shift for
every frame and camera, as a change of scene lighting would), and shifts each camera's image by its
own small offset (a moved camera). Hue stays within a small range on purpose: the skill names of a
tabletop (the red block, the blue block) are colours, and a large hue shift would teach the model
that they are not.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class AugmentConfig:
    """``--augment.*``: augmented copies of every training episode (the validation split stays
    plain, so early stopping and the peak search score the real looks). One view is kisa-train's
    default: measured on unseen looks and another hand it names more segments right at no cost in
    the training look (docs/results.md, issue 32); ``--augment.views=0`` trains on the plain frames
    only (the paper), at the cost of one fewer embedding pass over the training episodes."""

    views: int = 1  # augmented copies of each training episode, embedded once and cached; 0 = none
    brightness: float = 0.3  # factor drawn from [1 - b, 1 + b]
    contrast: float = 0.3
    saturation: float = 0.3
    hue: float = 0.02  # shift drawn from [-h, h] (of a full turn)
    translate: float = 0.05  # per-camera shift, up to this fraction of the image side
    seed: int = 0

    def __post_init__(self):
        if self.views < 0:
            raise ValueError(f"augment.views must be >= 0, got {self.views}.")
        for name in ("brightness", "contrast", "saturation"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"augment.{name} must be in [0, 1), got {getattr(self, name)}.")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"augment.hue must be in [0, 0.5], got {self.hue}.")
        if not 0.0 <= self.translate < 0.5:
            raise ValueError(f"augment.translate must be in [0, 0.5), got {self.translate}.")

    def view(self, index: int) -> FrameAugmentation:
        if not 0 <= index < self.views:
            raise IndexError(f"view {index} of {self.views} augmented views")
        return FrameAugmentation(self, index)


def _stream(*parts) -> np.random.Generator:
    digest = hashlib.sha256(repr(parts).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


@dataclass(frozen=True)
class FrameAugmentation:
    """One augmented view: deterministic in (config, view, episode, camera)."""

    config: AugmentConfig
    index: int

    @property
    def id(self) -> str:
        c = self.config
        return (
            f"aug-b{c.brightness}-c{c.contrast}-s{c.saturation}-h{c.hue}-t{c.translate}-seed{c.seed}"
            f"-view{self.index}"
        )

    def params(self, episode_index: int, camera_key: str) -> dict[str, float]:
        """The view's look for one episode (shared by its cameras) and this camera's shift."""
        c = self.config
        look = _stream(c.seed, self.index, int(episode_index))
        params = {
            "brightness": float(look.uniform(1 - c.brightness, 1 + c.brightness)),
            "contrast": float(look.uniform(1 - c.contrast, 1 + c.contrast)),
            "saturation": float(look.uniform(1 - c.saturation, 1 + c.saturation)),
            "hue": float(look.uniform(-c.hue, c.hue)),
        }
        shift = _stream(c.seed, self.index, int(episode_index), camera_key)
        params["dx"], params["dy"] = (float(v) for v in shift.uniform(-c.translate, c.translate, 2))
        return params

    def __call__(self, frames: np.ndarray, episode_index: int, camera_key: str) -> np.ndarray:
        """uint8 [T, H, W, 3] frames of one camera of one episode -> the view's frames, same shape."""
        from torchvision.transforms.v2 import functional as F

        p = self.params(episode_index, camera_key)
        x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2)
        x = F.adjust_brightness(x, p["brightness"])
        x = F.adjust_contrast(x, p["contrast"])
        x = F.adjust_saturation(x, p["saturation"])
        if p["hue"]:
            x = F.adjust_hue(x, p["hue"])
        h, w = x.shape[-2:]
        dx, dy = round(p["dx"] * w), round(p["dy"] * h)
        if dx or dy:  # shift with edge padding (no black border a camera would never see)
            x = F.pad(x, [abs(dx), abs(dy), abs(dx), abs(dy)], padding_mode="edge")
            x = x[..., abs(dy) - dy : abs(dy) - dy + h, abs(dx) - dx : abs(dx) - dx + w]
        return x.permute(0, 2, 3, 1).contiguous().numpy()
