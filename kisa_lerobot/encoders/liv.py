"""LIV (Ma et al. 2023) image and text encoders, for users who have the published weight file.

LIV is OpenAI CLIP RN50 fine-tuned with a language-image value objective; its two towers share
one embedding space, so raw image-text similarity is meaningful (the paper's LIV-L baseline).
Published layout: `torch.save({"liv": DataParallel(LIV).state_dict()})`, keys
`module.model.<OpenAI CLIP key>` (see `clip_resnet.py`). Image input as in LIV's forward:
uint8 / 255, Resize(224, bicubic) + CenterCrop(224), CLIP mean/std. The text side needs CLIP's
BPE tokenizer: pass `tokenizer=DIR` holding `tokenizer.json` or `vocab.json` + `merges.txt` (any
openai/clip-* tokenizer folder; the BPE is the same one OpenAI's `clip.tokenize` uses).
"""

from __future__ import annotations

from pathlib import Path

import torch

from kisa_lerobot.encoders.base import TextEncoder, VisionEncoder, file_digest, freeze, normalized_pixels
from kisa_lerobot.encoders.clip_resnet import CLIP_MEAN, CLIP_STD, CLIPResNet, config_from_state_dict
from kisa_lerobot.encoders.weights import load_state_dict_file, load_strict, strip_prefix, unwrap

LIV_PREFIX = "module.model."
_OPENAI_EXTRA_KEYS = ("input_resolution", "context_length", "vocab_size")


def load_liv_model(weights: str | Path) -> CLIPResNet:
    """CLIPResNet with LIV's weights, sizes inferred from the file; strict key check."""
    if weights is None:
        raise ValueError("liv needs a weights file (weights=PATH): no LIV weights ship with this project.")
    path = Path(weights)
    what = f"LIV weights {path}"
    state = strip_prefix(unwrap(load_state_dict_file(path), ("liv",)), LIV_PREFIX, (), what)
    for k in _OPENAI_EXTRA_KEYS:
        state.pop(k, None)
    model = load_strict(CLIPResNet(config_from_state_dict(state)), state, what)
    return freeze(model)


class LIVVisionEncoder(VisionEncoder):
    def __init__(
        self,
        weights: str | Path,
        image_size: int | None = None,
        device: str = "cpu",
        center_crop: bool = True,
    ):
        model = load_liv_model(weights)
        native = model.cfg.image_resolution
        if image_size is not None and int(image_size) != native:
            raise ValueError(
                f"LIV's attention-pooling head is fixed to {native}px inputs by its weights; got image_size="
                f"{image_size}. Leave image_size unset (or {native})."
            )
        self.device = torch.device(device)
        self.model = model.to(self.device)
        self.image_size = native
        self.center_crop = bool(center_crop)
        self.dim = model.cfg.embed_dim
        crop = "crop" if center_crop else "squash"
        self.name = f"liv-rn@sha256-{file_digest(weights)}/{native}px-{crop}"

    def preprocess(self, frames: torch.Tensor) -> torch.Tensor:
        return normalized_pixels(
            frames, self.image_size, CLIP_MEAN, CLIP_STD, center_crop=self.center_crop, mode="bicubic"
        )

    def _encode_batch(self, frames: torch.Tensor) -> torch.Tensor:
        return self.model.encode_image(self.preprocess(frames))


def load_clip_bpe_tokenizer(tokenizer: str | Path | None, who: str):
    """transformers CLIPTokenizer from a local folder (vocab.json + merges.txt), never the hub."""
    if tokenizer is None:
        raise ValueError(
            f"{who} text encoding needs CLIP's BPE tokenizer: pass tokenizer=DIR with vocab.json and merges.txt "
            "(e.g. a saved openai/clip-vit-base-patch32 tokenizer folder)."
        )
    from transformers import CLIPTokenizer

    path = Path(tokenizer)
    if not (path / "tokenizer.json").is_file() and not (
        (path / "vocab.json").is_file() and (path / "merges.txt").is_file()
    ):
        raise FileNotFoundError(
            f"{path} is not a CLIP tokenizer folder: it needs tokenizer.json, or vocab.json + merges.txt"
        )
    return CLIPTokenizer.from_pretrained(str(path), local_files_only=True)


class LIVTextEncoder(TextEncoder):
    def __init__(self, weights: str | Path, tokenizer: str | Path | None = None, device: str = "cpu"):
        self.tokenizer = load_clip_bpe_tokenizer(tokenizer, "LIV")
        model = load_liv_model(weights)
        if len(self.tokenizer) > model.cfg.vocab_size:
            raise ValueError(
                f"tokenizer {tokenizer} has {len(self.tokenizer)} tokens but LIV's embedding has {model.cfg.vocab_size}"
            )
        self.device = torch.device(device)
        self.model = model.to(self.device)
        self.dim = model.cfg.embed_dim
        self.name = f"liv-text@sha256-{file_digest(weights)}"

    def _encode_batch(self, texts: list[str]) -> torch.Tensor:
        ctx = self.model.cfg.context_length
        tok = self.tokenizer(
            texts, padding="max_length", truncation=True, max_length=ctx, return_tensors="pt"
        )
        ids = tok["input_ids"].to(self.device)
        eot = tok["attention_mask"].sum(-1).to(self.device) - 1  # position of the end-of-text token
        ids = ids.masked_fill(tok["attention_mask"].to(self.device) == 0, 0)  # OpenAI pads with 0
        return self.model.encode_text(ids, eot_positions=eot)
