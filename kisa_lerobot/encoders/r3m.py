"""R3M (Nair et al. 2022) vision encoder, for users who have the published weight file.

Published layout: `torch.save({"r3m": DataParallel(R3M).state_dict()})`, i.e. keys
`module.convnet.<torchvision resnet key>` (classifier replaced by Identity, so no `fc.*`) plus
the language-reward head `module.lang_enc.*` / `module.lang_rew.*`, which is dropped here just as
the official `load_r3m` drops it. Features: pooled ResNet output (2048-d for ResNet-50, 512-d for
18/34). Input: uint8 / 255, ImageNet mean/std, Resize(256) + CenterCrop(224).
The official .pt files are full pickles of a DataParallel wrapper's state dict; they load with
`weights_only=True` because they hold only tensors, otherwise re-save them as .safetensors.
"""

from __future__ import annotations

from kisa_lerobot.encoders.resnet import TorchvisionResNetEncoder


class R3MEncoder(TorchvisionResNetEncoder):
    family = "r3m"
    wrapper_keys = ("r3m",)
    prefix = "module.convnet."
    ignore_prefixes = ("module.lang_enc.", "module.lang_rew.")
    has_fc = False
