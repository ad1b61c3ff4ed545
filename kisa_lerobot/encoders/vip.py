"""VIP (Ma et al. 2023) vision encoder, for users who have the published weight file.

Published layout: `torch.save({"vip": DataParallel(VIP).state_dict()})`, keys
`module.convnet.<torchvision resnet50 key>`, where VIP replaced the classifier by a
`Linear(2048, hidden_dim=1024)` head that is part of the representation: VIP features are the
1024-d output of `convnet.fc` (the head size is read from the file). Input: uint8 / 255,
ImageNet mean/std, Resize(256) + CenterCrop(224).
"""

from __future__ import annotations

from kisa_lerobot.encoders.resnet import TorchvisionResNetEncoder


class VIPEncoder(TorchvisionResNetEncoder):
    family = "vip"
    wrapper_keys = ("vip",)
    prefix = "module.convnet."
    ignore_prefixes = ()
    has_fc = True
