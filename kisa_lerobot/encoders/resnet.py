"""torchvision ResNets rebuilt from a state dict, and the ImageNet preprocessing R3M / VIP use.

R3M and VIP are torchvision ResNets trained with robot-video objectives; their checkpoints are
plain state dicts of the `convnet` (R3M: no classifier; VIP: a 2048 -> 1024 linear head in
`convnet.fc`). The depth (18 / 34 / 50 / 101) is read from the keys, so one loader fits every
published size.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from kisa_lerobot.encoders.base import VisionEncoder, file_digest, freeze, normalized_pixels
from kisa_lerobot.encoders.weights import (
    WeightsMismatchError,
    load_state_dict_file,
    load_strict,
    strip_prefix,
    unwrap,
)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_DEPTHS = {
    ((2, 2, 2, 2), False): 18,
    ((3, 4, 6, 3), False): 34,
    ((3, 4, 6, 3), True): 50,
    ((3, 4, 23, 3), True): 101,
}


def resnet_depth(state: dict[str, torch.Tensor]) -> int:
    """ResNet depth from the block counts of layer1..layer4 and whether blocks are bottlenecks."""
    counts = tuple(len({k.split(".")[1] for k in state if k.startswith(f"layer{i}.")}) for i in range(1, 5))
    bottleneck = any(k.endswith("conv3.weight") for k in state)
    depth = _DEPTHS.get((counts, bottleneck))
    if depth is None:
        raise WeightsMismatchError(
            f"not a torchvision ResNet-18/34/50/101 state dict (layer block counts {counts}, bottleneck={bottleneck})"
        )
    return depth


def build_resnet(depth: int, fc_out: int | None) -> nn.Module:
    """Random-init torchvision ResNet; `fc_out=None` replaces the classifier with Identity."""
    import torchvision

    model = getattr(torchvision.models, f"resnet{depth}")(weights=None)
    in_features = model.fc.in_features
    model.fc = nn.Identity() if fc_out is None else nn.Linear(in_features, fc_out)
    return model


class TorchvisionResNetEncoder(VisionEncoder):
    """Frozen ResNet from a published checkpoint: uint8 -> /255 -> ImageNet normalisation.

    `center_crop=True` reproduces the official `Resize(256) + CenterCrop(224)` (scaled to
    `image_size`); `False` squashes the whole frame into the square.
    """

    family: str = "resnet"
    wrapper_keys: tuple[str, ...] = ()
    prefix: str = "module.convnet."
    ignore_prefixes: tuple[str, ...] = ()
    has_fc: bool = False

    def __init__(
        self, weights: str | Path, image_size: int = 224, device: str = "cpu", center_crop: bool = True
    ):
        if weights is None:
            raise ValueError(
                f"{self.family} needs a weights file (weights=PATH): no {self.family} weights ship with this "
                "project or can be downloaded at run time."
            )
        path = Path(weights)
        what = f"{self.family} weights {path}"
        state = strip_prefix(
            unwrap(load_state_dict_file(path), self.wrapper_keys), self.prefix, self.ignore_prefixes, what
        )
        has_fc = "fc.weight" in state
        if has_fc != self.has_fc:
            raise WeightsMismatchError(
                f"{what}: {'unexpected' if has_fc else 'missing'} classifier keys convnet.fc.*; "
                f"{self.family} checkpoints {'have' if self.has_fc else 'do not have'} one. Wrong model family?"
            )
        depth = resnet_depth(state)
        fc_out = int(state["fc.weight"].shape[0]) if has_fc else None
        model = load_strict(build_resnet(depth, fc_out), state, what)
        self.device = torch.device(device)
        self.model = freeze(model.to(self.device))
        self.image_size = int(image_size)
        self.center_crop = bool(center_crop)
        self.dim = fc_out or int(
            model.layer4[-1].conv3.out_channels if depth >= 50 else model.layer4[-1].conv2.out_channels
        )
        crop = "crop" if center_crop else "squash"
        self.name = f"{self.family}-resnet{depth}@sha256-{file_digest(path)}/{self.image_size}px-{crop}"

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        """uint8 [B,H,W,3] -> normalised float [B,3,S,S] exactly as fed to the network."""
        return normalized_pixels(
            frames, self.image_size, IMAGENET_MEAN, IMAGENET_STD, center_crop=self.center_crop
        )

    def _encode_batch(self, frames: torch.Tensor) -> torch.Tensor:
        return self.model(self.preprocess(frames))
