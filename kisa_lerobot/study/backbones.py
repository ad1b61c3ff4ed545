"""The frozen backbones the study's stages share, loaded once and only if a stage needs them."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from kisa_lerobot.study.config import Resolved


class Encoders:
    """EfficientNet-Lite0 at the study's image size and MiniLM, on the study's device."""

    def __init__(self, r: Resolved):
        self.r = r
        self._vision = self._text = None

    @property
    def vision(self):
        if self._vision is None:
            from kisa_lerobot.encoders import make_vision_encoder

            self._vision = make_vision_encoder(
                "efficientnet-lite0", image_size=self.r.kisa_image_size, device=self.r.device
            )
        return self._vision

    @property
    def text(self):
        if self._text is None:
            from kisa_lerobot.encoders import make_text_encoder

            self._text = make_text_encoder("minilm", device=self.r.device)
        return self._text
