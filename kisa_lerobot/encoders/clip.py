"""CLIP image and text encoders through transformers, from a local model folder.

For users who have a CLIP checkpoint saved with `save_pretrained` (config.json +
model.safetensors, plus the tokenizer files for text). Loaded with `local_files_only=True`, so
a missing file is an error, never a download. Image preprocessing is done on tensors (the PIL
processor is slow): uint8 / 255, bicubic Resize + CenterCrop to the model's image size, CLIP
mean/std. Features are the projected embeddings (`get_image_features` / `get_text_features`).
"""

from __future__ import annotations

from pathlib import Path

import torch

from kisa_lerobot.encoders.base import TextEncoder, VisionEncoder, file_digest, freeze, normalized_pixels
from kisa_lerobot.encoders.clip_resnet import CLIP_MEAN, CLIP_STD
from kisa_lerobot.encoders.liv import load_clip_bpe_tokenizer


def _model_dir(weights: str | Path | None) -> Path:
    if weights is None:
        raise ValueError(
            "clip needs weights=DIR, a folder saved with CLIPModel.save_pretrained; none ship here."
        )
    path = Path(weights)
    if not (path / "config.json").is_file():
        raise FileNotFoundError(f"{path} is not a transformers model folder (no config.json)")
    return path


def load_clip_model(weights: str | Path):
    from transformers import CLIPModel

    path = _model_dir(weights)
    model, info = CLIPModel.from_pretrained(str(path), local_files_only=True, output_loading_info=True)
    bad = {k: v for k, v in info.items() if k in ("missing_keys", "unexpected_keys", "mismatched_keys") and v}
    if bad:
        raise ValueError(f"CLIP weights in {path} do not fit its config: {bad}")
    return freeze(model), path


def _digest(path: Path) -> str:
    files = sorted(path.glob("*.safetensors")) or sorted(path.glob("*.bin"))
    if not files:
        raise FileNotFoundError(f"{path} has no model.safetensors")
    return file_digest(files[0])


def _features(out) -> torch.Tensor:
    """transformers >= 5 returns an output object whose pooler_output is the projection."""
    return out if isinstance(out, torch.Tensor) else out.pooler_output


class CLIPVisionEncoder(VisionEncoder):
    def __init__(
        self,
        weights: str | Path,
        image_size: int | None = None,
        device: str = "cpu",
        center_crop: bool = True,
    ):
        model, path = load_clip_model(weights)
        native = int(model.config.vision_config.image_size)
        self.image_size = native if image_size is None else int(image_size)
        self._interpolate = self.image_size != native
        self.device = torch.device(device)
        self.model = model.to(self.device)
        self.center_crop = bool(center_crop)
        self.dim = int(model.config.projection_dim)
        crop = "crop" if center_crop else "squash"
        self.name = f"clip@sha256-{_digest(path)}/{self.image_size}px-{crop}"

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        return normalized_pixels(
            frames, self.image_size, CLIP_MEAN, CLIP_STD, center_crop=self.center_crop, mode="bicubic"
        )

    def _encode_batch(self, frames: torch.Tensor) -> torch.Tensor:
        out = self.model.get_image_features(
            pixel_values=self.preprocess(frames), interpolate_pos_encoding=self._interpolate
        )
        return _features(out)


class CLIPTextEncoder(TextEncoder):
    def __init__(self, weights: str | Path, tokenizer: str | Path | None = None, device: str = "cpu"):
        model, path = load_clip_model(weights)
        self.tokenizer = load_clip_bpe_tokenizer(tokenizer if tokenizer is not None else path, "CLIP")
        self.device = torch.device(device)
        self.model = model.to(self.device)
        self.dim = int(model.config.projection_dim)
        self.max_length = int(model.config.text_config.max_position_embeddings)
        self.name = f"clip-text@sha256-{_digest(path)}"

    def _encode_batch(self, texts: list[str]) -> torch.Tensor:
        tok = self.tokenizer(
            texts, padding=True, truncation=True, max_length=self.max_length, return_tensors="pt"
        )
        out = self.model.get_text_features(
            input_ids=tok["input_ids"].to(self.device), attention_mask=tok["attention_mask"].to(self.device)
        )
        return _features(out)
