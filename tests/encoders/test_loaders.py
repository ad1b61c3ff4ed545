"""R3M / VIP / LIV / CLIP loaders against randomly initialised models of the same architecture.

No real weights exist offline, so each test builds the architecture with random weights (and
random BatchNorm statistics, so eval-mode BN matters), saves it in the published key layout,
loads it through our loader and checks that the features are the reference model's.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torchvision
from safetensors.torch import save_file
from torch import nn

from kisa_lerobot.encoders import make_text_encoder, make_vision_encoder
from kisa_lerobot.encoders.clip_resnet import CLIP_MEAN, CLIP_STD, CLIPResNet, CLIPResNetConfig
from kisa_lerobot.encoders.resnet import IMAGENET_MEAN, IMAGENET_STD
from kisa_lerobot.encoders.weights import WeightsMismatchError

SIZE = 64


def _randomise_bn(model: nn.Module, seed: int) -> nn.Module:
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.num_features, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(m.num_features, generator=g) * 0.1)
    return model.eval()


def _frames(n=3, size=SIZE, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, size, size, 3), dtype=np.uint8)


def _normalise(frames: np.ndarray, mean, std) -> torch.Tensor:
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255.0
    return (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)


def _contiguous(state):
    return {k: v.contiguous() for k, v in state.items()}


# ---------------------------------------------------------------- R3M / VIP (torchvision ResNets)


@pytest.fixture(scope="module")
def r3m_ref():
    torch.manual_seed(0)
    model = torchvision.models.resnet18(weights=None)
    model.fc = nn.Identity()
    return _randomise_bn(model, 1)


@pytest.fixture(scope="module")
def vip_ref():
    torch.manual_seed(1)
    model = torchvision.models.resnet50(weights=None)
    model.fc = nn.Linear(2048, 1024)
    return _randomise_bn(model, 2)


def _r3m_checkpoint(ref: nn.Module) -> dict:
    state = {f"module.convnet.{k}": v for k, v in ref.state_dict().items()}
    state["module.lang_rew.pred.0.weight"] = torch.randn(4, 4)  # the language head R3M's loader drops
    return {"r3m": state}


def test_r3m_pt_checkpoint_matches_reference(tmp_path, r3m_ref):
    path = tmp_path / "r3m.pt"
    torch.save(_r3m_checkpoint(r3m_ref), path)
    enc = make_vision_encoder("r3m", weights=str(path), image_size=SIZE, center_crop=False)
    frames = _frames()
    with torch.no_grad():
        ref = r3m_ref(_normalise(frames, IMAGENET_MEAN, IMAGENET_STD))
    out = enc.encode_frames(frames)
    assert enc.dim == 512 and out.shape == (3, 512)
    assert enc.name.startswith("r3m-resnet18@sha256-") and enc.name.endswith(f"/{SIZE}px-squash")
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-5)


def test_r3m_flat_safetensors_and_center_crop(tmp_path, r3m_ref):
    path = tmp_path / "r3m.safetensors"
    save_file(_contiguous({f"module.convnet.{k}": v for k, v in r3m_ref.state_dict().items()}), str(path))
    enc = make_vision_encoder("r3m", weights=str(path), image_size=SIZE)  # official Resize + CenterCrop
    frames = _frames(2, size=80)
    out = enc.encode_frames(frames)
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float()
    x = torch.nn.functional.interpolate(
        x, size=(73, 73), mode="bilinear", antialias=True, align_corners=False
    )
    x = x[..., 4 : 4 + SIZE, 4 : 4 + SIZE] / 255.0  # short side 64*256/224 = 73, centre crop 64
    x = (x - torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        torch.testing.assert_close(out, r3m_ref(x), rtol=1e-4, atol=1e-5)


def test_vip_matches_reference_1024d(tmp_path, vip_ref):
    path = tmp_path / "vip.pt"
    torch.save({"vip": {f"module.convnet.{k}": v for k, v in vip_ref.state_dict().items()}}, path)
    enc = make_vision_encoder("vip", weights=str(path), image_size=SIZE, center_crop=False)
    frames = _frames(2)
    with torch.no_grad():
        ref = vip_ref(_normalise(frames, IMAGENET_MEAN, IMAGENET_STD))
    out = enc.encode_frames(frames)
    assert enc.dim == 1024 and enc.name.startswith("vip-resnet50@")
    torch.testing.assert_close(out, ref, rtol=1e-4, atol=1e-4)


def test_resnet_checkpoint_errors(tmp_path, r3m_ref):
    good = {f"module.convnet.{k}": v for k, v in r3m_ref.state_dict().items()}

    def attempt(state, name="r3m"):
        path = tmp_path / f"{len(list(tmp_path.iterdir()))}.pt"
        torch.save(state, path)
        return make_vision_encoder(name, weights=str(path), image_size=SIZE)

    missing = dict(good)
    missing.pop("layer3.0.bn1.running_var".join(["module.convnet.", ""]))
    with pytest.raises(WeightsMismatchError, match="1 missing keys"):
        attempt(missing)
    with pytest.raises(WeightsMismatchError, match="unexpected keys outside"):
        attempt({**good, "module.critic.weight": torch.zeros(1)})
    with pytest.raises(WeightsMismatchError, match="no keys start with"):
        attempt({k.replace("module.convnet.", "backbone."): v for k, v in good.items()})
    with pytest.raises(WeightsMismatchError, match="missing classifier"):
        attempt(good, name="vip")  # an R3M file given to the VIP loader
    with pytest.raises(FileNotFoundError):
        make_vision_encoder("r3m", weights=str(tmp_path / "nope.pt"))


def test_pickled_modules_are_refused(tmp_path, r3m_ref):
    path = tmp_path / "whole_model.pt"
    torch.save({"r3m": r3m_ref}, path)  # a pickled nn.Module, not a state dict
    with pytest.raises(ValueError, match="weights_only=True"):
        make_vision_encoder("r3m", weights=str(path))


# ---------------------------------------------------------------- a tiny CLIP BPE tokenizer


@pytest.fixture(scope="module")
def clip_tokenizer_dir(tmp_path_factory):
    """A real CLIP BPE tokenizer with a tiny vocabulary (every byte, a few merges, SOT/EOT last)."""
    from transformers.convert_slow_tokenizer import bytes_to_unicode

    d = tmp_path_factory.mktemp("clip_tok")
    chars = list(bytes_to_unicode().values())
    merges = [("o", "p"), ("op", "e"), ("d", "r"), ("t", "h"), ("th", "e</w>")]
    vocab = chars + [c + "</w>" for c in chars] + ["op", "ope", "dr", "th", "the</w>"]
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    (d / "vocab.json").write_text(json.dumps({t: i for i, t in enumerate(vocab)}))
    (d / "merges.txt").write_text("#version: 0.2\n" + "\n".join(" ".join(m) for m in merges) + "\n")
    return d


TEXTS = ["open the drawer", "close the drawer", "push the red block to the left"]


# ---------------------------------------------------------------- LIV (CLIP RN in OpenAI layout)

TINY_LIV = CLIPResNetConfig(
    embed_dim=32,
    image_resolution=SIZE,
    vision_layers=(1, 2, 1, 1),
    vision_width=8,
    context_length=40,
    vocab_size=519,
    transformer_width=64,
    transformer_heads=1,
    transformer_layers=2,
)


@pytest.fixture(scope="module")
def liv_file(tmp_path_factory):
    torch.manual_seed(3)
    ref = _randomise_bn(CLIPResNet(TINY_LIV), 4)
    path = tmp_path_factory.mktemp("liv") / "liv.pt"
    torch.save({"liv": {f"module.model.{k}": v for k, v in ref.state_dict().items()}}, path)
    return ref, path


def test_liv_key_layout_is_openais(liv_file):
    _, path = liv_file
    keys = set(torch.load(path, weights_only=True)["liv"])
    for k in [
        "module.model.visual.conv1.weight",
        "module.model.visual.layer1.0.downsample.0.weight",
        "module.model.visual.attnpool.positional_embedding",
        "module.model.visual.attnpool.c_proj.weight",
        "module.model.transformer.resblocks.0.attn.in_proj_weight",
        "module.model.transformer.resblocks.1.mlp.c_fc.weight",
        "module.model.token_embedding.weight",
        "module.model.text_projection",
        "module.model.logit_scale",
    ]:
        assert k in keys, k


def test_liv_image_and_text_match_reference(liv_file, clip_tokenizer_dir):
    ref, path = liv_file
    venc = make_vision_encoder("liv", weights=str(path), center_crop=False)
    assert venc.image_size == SIZE and venc.dim == 32
    frames = _frames(2)
    with torch.no_grad():
        want = ref.encode_image(_normalise(frames, CLIP_MEAN, CLIP_STD))
    torch.testing.assert_close(venc.encode_frames(frames), want, rtol=1e-4, atol=1e-5)

    tenc = make_text_encoder("liv", weights=str(path), tokenizer=str(clip_tokenizer_dir))
    from transformers import CLIPTokenizer

    tok = CLIPTokenizer.from_pretrained(str(clip_tokenizer_dir))
    ids = torch.zeros(len(TEXTS), TINY_LIV.context_length, dtype=torch.long)  # OpenAI clip.tokenize layout
    for i, t in enumerate(TEXTS):
        row = tok(t)["input_ids"]
        ids[i, : len(row)] = torch.tensor(row)
    with torch.no_grad():
        want = ref.encode_text(ids)  # OpenAI's rule: feature at argmax id (= end of text)
    torch.testing.assert_close(tenc.encode_texts(TEXTS), want, rtol=1e-4, atol=1e-5)


def test_liv_errors(liv_file, tmp_path):
    _, path = liv_file
    with pytest.raises(ValueError, match="fixed to 64px"):
        make_vision_encoder("liv", weights=str(path), image_size=224)
    with pytest.raises(ValueError, match="tokenizer"):
        make_text_encoder("liv", weights=str(path))
    state = torch.load(path, weights_only=True)["liv"]
    state.pop("module.model.ln_final.bias")
    bad = tmp_path / "bad.pt"
    torch.save({"liv": state}, bad)
    with pytest.raises(WeightsMismatchError, match="missing keys.*ln_final.bias"):
        make_vision_encoder("liv", weights=str(bad))


# ---------------------------------------------------------------- CLIP through transformers


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory, clip_tokenizer_dir):
    from transformers import CLIPConfig, CLIPModel, CLIPTokenizer

    tok = CLIPTokenizer.from_pretrained(str(clip_tokenizer_dir))
    cfg = CLIPConfig(
        text_config=dict(
            vocab_size=len(tok),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            max_position_embeddings=40,
            bos_token_id=tok.bos_token_id,
            eos_token_id=tok.eos_token_id,
            pad_token_id=tok.pad_token_id,
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=32,
            patch_size=8,
        ),
        projection_dim=24,
    )
    torch.manual_seed(5)
    model = CLIPModel(cfg).eval()
    d = tmp_path_factory.mktemp("clip") / "tiny-clip"
    model.save_pretrained(d)
    tok.save_pretrained(d)
    return model, d


def _feat(out):
    return out if isinstance(out, torch.Tensor) else out.pooler_output


def test_clip_image_and_text_match_reference(clip_dir):
    model, d = clip_dir
    from transformers import CLIPTokenizer

    venc = make_vision_encoder("clip", weights=str(d), center_crop=False)
    assert venc.dim == 24 and venc.image_size == 32
    frames = _frames(3, size=32)
    with torch.no_grad():
        want = _feat(model.get_image_features(pixel_values=_normalise(frames, CLIP_MEAN, CLIP_STD)))
    torch.testing.assert_close(venc.encode_frames(frames), want, rtol=1e-4, atol=1e-5)

    tenc = make_text_encoder("clip", weights=str(d))
    tok = CLIPTokenizer.from_pretrained(str(d))
    with torch.no_grad():
        want = torch.cat([_feat(model.get_text_features(**tok([t], return_tensors="pt"))) for t in TEXTS])
    torch.testing.assert_close(tenc.encode_texts(TEXTS), want, rtol=1e-4, atol=1e-5)


def test_clip_missing_folder_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no config.json"):
        make_vision_encoder("clip", weights=str(tmp_path))
