"""Build encoders by name, so configs and checkpoints can name a backbone with one string.

Imports are lazy: asking for EfficientNet never imports transformers, and vice versa.
"""

from __future__ import annotations

from collections.abc import Callable

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.encoders.base import TextEncoder, VisionEncoder


def _efficientnet(weights, image_size, device, **kw):
    from kisa_lerobot.encoders.efficientnet import EfficientNetLite0Encoder

    return EfficientNetLite0Encoder(weights=weights, image_size=image_size or 112, device=device, **kw)


def _r3m(weights, image_size, device, **kw):
    from kisa_lerobot.encoders.r3m import R3MEncoder

    return R3MEncoder(weights=weights, image_size=image_size or 224, device=device, **kw)


def _vip(weights, image_size, device, **kw):
    from kisa_lerobot.encoders.vip import VIPEncoder

    return VIPEncoder(weights=weights, image_size=image_size or 224, device=device, **kw)


def _liv(weights, image_size, device, **kw):
    from kisa_lerobot.encoders.liv import LIVVisionEncoder

    return LIVVisionEncoder(weights=weights, image_size=image_size, device=device, **kw)


def _clip(weights, image_size, device, **kw):
    from kisa_lerobot.encoders.clip import CLIPVisionEncoder

    return CLIPVisionEncoder(weights=weights, image_size=image_size, device=device, **kw)


def _minilm(weights, device, **kw):
    from kisa_lerobot.encoders.minilm import MiniLMEncoder

    return MiniLMEncoder(weights=weights, device=device, **kw)


def _liv_text(weights, device, **kw):
    from kisa_lerobot.encoders.liv import LIVTextEncoder

    return LIVTextEncoder(weights=weights, device=device, **kw)


def _clip_text(weights, device, **kw):
    from kisa_lerobot.encoders.clip import CLIPTextEncoder

    return CLIPTextEncoder(weights=weights, device=device, **kw)


VISION_ENCODERS: dict[str, Callable[..., VisionEncoder]] = {
    "efficientnet-lite0": _efficientnet,
    "r3m": _r3m,
    "vip": _vip,
    "liv": _liv,
    "clip": _clip,
}
TEXT_ENCODERS: dict[str, Callable[..., TextEncoder]] = {
    "minilm": _minilm,
    "liv": _liv_text,
    "clip": _clip_text,
}
NEEDS_WEIGHTS = {"r3m", "vip", "liv", "clip"}


def _lookup(table: dict, kind: str, name: str, weights) -> Callable:
    if name not in table:
        raise ConfigError(f"unknown {kind} encoder {name!r}; known names: {sorted(table)}")
    if name in NEEDS_WEIGHTS and weights is None:
        raise ConfigError(
            f"{kind} encoder {name!r} needs weights=PATH to your own weight file or folder: no {name} weights "
            "ship with this project and nothing is downloaded. The encoders that run out of the box are "
            f"{sorted(set(table) - NEEDS_WEIGHTS)}."
        )
    return table[name]


def make_vision_encoder(
    name: str = "efficientnet-lite0",
    weights: str | None = None,
    image_size: int | None = None,
    device: str = "cpu",
    **kwargs,
) -> VisionEncoder:
    """Frozen vision encoder by name. `image_size=None` uses the encoder's default
    (112 for EfficientNet-Lite0, 224 for R3M / VIP, the weights' native size for LIV / CLIP)."""
    return _lookup(VISION_ENCODERS, "vision", name, weights)(weights, image_size, device, **kwargs)


def make_text_encoder(
    name: str = "minilm", weights: str | None = None, device: str = "cpu", **kwargs
) -> TextEncoder:
    """Frozen text encoder by name; LIV needs `tokenizer=DIR` (CLIP BPE files) in kwargs."""
    return _lookup(TEXT_ENCODERS, "text", name, weights)(weights, device, **kwargs)
