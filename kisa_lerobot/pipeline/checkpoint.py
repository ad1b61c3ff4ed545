"""KISA checkpoints: safetensors weights + one JSON config, never pickle.

A checkpoint folder holds

- ``config.json``: everything needed to rebuild and to refuse misuse — the vision / text encoders
  (registry name, the encoder's identity string ``id`` which includes its weights and input size,
  feature size), the camera, the robot-state keys of the second input stream (if any), the frame sampling, the skill library and its sha256, the temporal
  module's sizes, the loss config it was trained with, the peak-picking parameters chosen on
  validation data, the chain-alignment prior (per-skill segment lengths of the training episodes)
  and parameters chosen on validation data, the training step and hyper-parameters;
- ``model.safetensors``: the temporal module's weights;
- ``skill_text.safetensors``: the frozen text embeddings of the library (row = skill index), so an
  annotator never has to load the text encoder;
- optionally ``refiner.safetensors``: the offline refiner's weights (``kisa_lerobot.model.refiner``),
  its sizes and the segmentation rule chosen on validation under ``refiner`` in ``config.json``;
- optionally ``optimizer.safetensors`` + ``optimizer.json`` (AdamW moments, param groups) and the RNG
  states, so training resumes exactly where it stopped.

Writes are atomic (a temporary folder next to the target, then ``os.replace``): a crash never leaves
a half-written checkpoint behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from kisa_lerobot.cli import UserError
from kisa_lerobot.data.skill_library import SkillLibrary
from kisa_lerobot.data.state import split_state_keys
from kisa_lerobot.encoders.embed import split_camera_key
from kisa_lerobot.encoders.sampling import FrameSampling
from kisa_lerobot.model.chain_alignment import ChainAlignConfig, DurationPrior
from kisa_lerobot.model.inference import PeakConfig
from kisa_lerobot.model.losses import LossConfig
from kisa_lerobot.model.temporal import TemporalConfig, TemporalModule

CHECKPOINT_FORMAT = "kisa-checkpoint"
CHECKPOINT_VERSION = 1
CONFIG_FILE = "config.json"
MODEL_FILE = "model.safetensors"
TEXT_FILE = "skill_text.safetensors"
REFINER_FILE = "refiner.safetensors"
OPTIMIZER_FILE = "optimizer.safetensors"
OPTIMIZER_JSON = "optimizer.json"


class CheckpointError(UserError, ValueError):
    """A checkpoint folder is missing files or is internally inconsistent."""


class CheckpointMismatchError(CheckpointError):
    """The checkpoint does not fit what it is used with (another encoder, another size)."""


class SkillLibraryMismatchError(UserError, ValueError):
    """A skill library differs from the one the checkpoint was trained with; the message lists how."""


@dataclass(frozen=True)
class EncoderSpec:
    """How to rebuild a frozen backbone and how to recognise it.

    ``name``: registry name (``make_vision_encoder(name, ...)``); ``id``: the encoder's own ``name``
    attribute (weights identity + input size), compared on load; ``dim``: feature size.
    """

    name: str
    id: str
    dim: int
    weights: str | None = None
    image_size: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def of_vision(cls, registry_name: str, encoder, weights: str | None = None) -> EncoderSpec:
        return cls(registry_name, encoder.name, int(encoder.dim), weights, int(encoder.image_size))

    @classmethod
    def of_text(cls, registry_name: str, encoder, weights: str | None = None) -> EncoderSpec:
        return cls(registry_name, encoder.name, int(encoder.dim), weights, None)


@dataclass
class KisaCheckpoint:
    """The content of a checkpoint folder (see the module docstring)."""

    vision: EncoderSpec
    text: EncoderSpec
    camera_key: str
    library: SkillLibrary
    temporal: TemporalConfig
    loss: LossConfig
    peak: PeakConfig
    sampling: FrameSampling
    state_dict: dict[str, torch.Tensor]
    text_embeddings: torch.Tensor
    step: int = 0
    train: dict[str, Any] = field(default_factory=dict)
    peak_selection: dict[str, Any] = field(default_factory=dict)
    # {"config": ChainAlignConfig, "durations": DurationPrior, "selection": summary}; {} = none fitted
    chain_alignment: dict[str, Any] = field(default_factory=dict)
    optimizer_state: dict | None = None
    rng_state: dict[str, torch.Tensor] | None = None
    sha256: str | None = None  # of model.safetensors, set by save / load
    # float features of the dataset fed beside the frames (e.g. "observation.state"), joined with '+';
    # None = vision only. Their normalisation statistics are buffers of the module (model.safetensors).
    state_keys: str | None = None
    # {"mean": [...], "std": [...]} of the state features on the training dataset (also buffers of the
    # module; kept here so the config says how the state was scaled)
    state_stats: dict[str, list[float]] | None = None
    # {"temporal": TemporalConfig dict, "rule": RefinerRule dict, "train": {...}}; {} = no refiner
    refiner: dict[str, Any] = field(default_factory=dict)
    refiner_state_dict: dict[str, torch.Tensor] | None = None

    def config_dict(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "vision_encoder": self.vision.to_dict(),
            "text_encoder": self.text.to_dict(),
            "camera_key": self.camera_key,
            "state_keys": self.state_keys,
            "state_stats": self.state_stats,
            "sampling": {"stride": self.sampling.stride, "num_frames": self.sampling.num_frames},
            "skill_library": self.library.to_dict(),
            "skill_library_sha256": self.library.sha256(),
            "temporal": self.temporal.to_dict(),
            "loss": self.loss.to_dict(),
            "peak": self.peak.to_dict(),
            "step": int(self.step),
            "train": self.train,
            "peak_selection": self.peak_selection,
            "chain_alignment": self.chain_alignment,
            "refiner": self.refiner,
        }

    @property
    def cameras(self) -> list[str]:
        """The camera keys KISA watches, in the order their embeddings are concatenated."""
        return split_camera_key(self.camera_key)

    @property
    def input_dim(self) -> int:
        """Width of a frame's features: the vision encoder's, once per camera."""
        return int(self.vision.dim) * len(self.cameras)

    @property
    def state_key_list(self) -> list[str]:
        """The robot-state features of the second stream, in order (empty: vision only)."""
        return split_state_keys(self.state_keys)

    def chain_aligner(self) -> tuple[DurationPrior, ChainAlignConfig]:
        """The duration prior and alignment parameters for aligning to a task's chain of skills."""
        doc = self.chain_alignment
        if not doc.get("durations") or not doc.get("config"):
            raise CheckpointError(
                "This checkpoint has no chain-alignment prior (it was written before kisa-train fitted "
                "one); retrain it, or annotate without align_to_task."
            )
        prior = DurationPrior(**doc["durations"])
        if len(prior.log_mean) != len(self.library):
            raise CheckpointError(
                f"The chain-alignment prior covers {len(prior.log_mean)} skills but the library has "
                f"{len(self.library)}; the config was edited."
            )
        return prior, ChainAlignConfig(**doc["config"])

    def build_module(self, device: str | torch.device = "cpu") -> TemporalModule:
        """The temporal module with the checkpoint's weights, in eval mode."""
        return _with_weights(self.temporal, self.state_dict, MODEL_FILE).to(device).eval()

    @property
    def has_refiner(self) -> bool:
        return bool(self.refiner) and self.refiner_state_dict is not None

    def build_refiner(self, device: str | torch.device = "cpu") -> TemporalModule:
        """The offline refiner with its weights, in eval mode (an error if the checkpoint has none)."""
        if not self.has_refiner:
            raise CheckpointError(
                "This checkpoint has no offline refiner (trained with --refiner.enabled=false or before it "
                "existed); annotate with refine=false, or retrain."
            )
        config = TemporalConfig(**self.refiner["temporal"])
        return _with_weights(config, self.refiner_state_dict, REFINER_FILE).to(device).eval()


def _with_weights(config: TemporalConfig, weights: dict[str, torch.Tensor], file: str) -> TemporalModule:
    """A module of ``config`` holding ``weights`` (read from ``file``); a mismatch names both."""
    module = TemporalModule(config)
    try:
        module.load_state_dict(weights, strict=True)
    except RuntimeError as e:
        raise CheckpointMismatchError(
            f"The weights in {file} do not fit the sizes in {CONFIG_FILE} ({config.to_dict()}): "
            f"{str(e).splitlines()[0]} ... The checkpoint is corrupt or its config was edited; retrain "
            "or restore the original config.json."
        ) from None
    return module


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 22), b""):
            h.update(chunk)
    return h.hexdigest()


def library_differences(expected: SkillLibrary, given: SkillLibrary) -> list[str]:
    """Human-readable differences between two libraries (empty when they are equal)."""
    if expected.sha256() == given.sha256():
        return []
    out = []
    exp_names, giv_names = list(expected.names), list(given.names)
    missing = [n for n in exp_names if n not in giv_names]
    extra = [n for n in giv_names if n not in exp_names]
    if missing:
        out.append(f"skills of the checkpoint missing from the given library: {missing}")
    if extra:
        out.append(f"skills not in the checkpoint: {extra}")
    common = [n for n in exp_names if n in giv_names]
    if not missing and not extra and exp_names != giv_names:
        out.append(f"same skills in another order: checkpoint {exp_names}, given {giv_names}")
    for n in common:
        a, b = expected[expected.index(n)], given[given.index(n)]
        if a.instructions != b.instructions:
            out.append(
                f"instructions of {n!r} differ: checkpoint {list(a.instructions)}, given {list(b.instructions)}"
            )
    return out or ["the libraries serialise differently (version or formatting)"]


def check_library(expected: SkillLibrary, given: SkillLibrary | None) -> None:
    """Raise ``SkillLibraryMismatchError`` naming every difference, unless ``given`` is None or equal."""
    if given is None:
        return
    if not isinstance(given, SkillLibrary):
        raise TypeError(f"skill_library must be a SkillLibrary, got {type(given).__name__}.")
    diffs = library_differences(expected, given)
    if diffs:
        raise SkillLibraryMismatchError(
            "The skill library differs from the one this checkpoint was trained with: "
            + "; ".join(diffs)
            + ". Skill indices would point to the wrong skills; pass the checkpoint's library "
            "(annotator.library) or train a checkpoint on the new library."
        )


def _flatten_optimizer(state: dict) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    tensors: dict[str, torch.Tensor] = {}
    meta: dict[str, Any] = {"param_groups": state["param_groups"], "state": {}}
    for idx, entry in state["state"].items():
        plain = {}
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{idx}.{key}"] = value.detach().cpu().contiguous()
            else:
                plain[key] = value
        meta["state"][str(idx)] = plain
    return tensors, meta


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict:
    state: dict[int, dict[str, Any]] = {int(k): dict(v) for k, v in meta["state"].items()}
    for name, value in tensors.items():
        if not name.startswith("state."):
            continue
        _, idx, key = name.split(".", 2)
        state.setdefault(int(idx), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def save_checkpoint(
    directory: str | Path,
    ckpt: KisaCheckpoint,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    generator: torch.Generator | None = None,
) -> Path:
    """Write ``ckpt`` with ``module``'s current weights (and optimizer / RNG state) to ``directory``.

    An existing checkpoint in ``directory`` is replaced atomically (training overwrites its own
    latest checkpoint); returns the folder. Sets ``ckpt.sha256`` and ``ckpt.state_dict``.
    """
    directory = Path(directory).expanduser().resolve()
    directory.parent.mkdir(parents=True, exist_ok=True)
    ckpt.state_dict = {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}
    tmp_parent = Path(tempfile.mkdtemp(prefix=f".{directory.name}.tmp-", dir=directory.parent))
    try:
        staged = tmp_parent / "ckpt"
        staged.mkdir()
        save_file(ckpt.state_dict, str(staged / MODEL_FILE), {"format": CHECKPOINT_FORMAT})
        save_file(
            {"text_embeddings": ckpt.text_embeddings.detach().cpu().float().contiguous()},
            str(staged / TEXT_FILE),
        )
        if ckpt.has_refiner:
            save_file(
                {k: v.detach().cpu().contiguous() for k, v in ckpt.refiner_state_dict.items()},
                str(staged / REFINER_FILE),
            )
        if optimizer is not None:
            tensors, meta = _flatten_optimizer(optimizer.state_dict())
            tensors["rng.torch"] = torch.get_rng_state()
            if generator is not None:
                tensors["rng.generator"] = generator.get_state()
            save_file(tensors, str(staged / OPTIMIZER_FILE))
            (staged / OPTIMIZER_JSON).write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        ckpt.sha256 = file_sha256(staged / MODEL_FILE)
        doc = ckpt.config_dict()
        doc["model_sha256"] = ckpt.sha256
        (staged / CONFIG_FILE).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        if directory.exists():
            os.replace(directory, tmp_parent / "previous")
        os.replace(staged, directory)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return directory


def _require(doc: dict, key: str, path: Path) -> Any:
    if key not in doc:
        raise CheckpointError(f"{path} has no {key!r}; it is not a complete kisa checkpoint config.")
    return doc[key]


def load_checkpoint(directory: str | Path, with_optimizer: bool = False) -> KisaCheckpoint:
    """Read a checkpoint folder (tensors on CPU). ``with_optimizer=True`` also reads the optimizer and
    RNG state (for resuming; an error if the checkpoint has none)."""
    directory = Path(directory)
    cfg_path = directory / CONFIG_FILE
    if not cfg_path.is_file():
        raise CheckpointError(
            f"{directory} is not a kisa checkpoint (no {CONFIG_FILE}); pass the folder written by kisa-train."
        )
    try:
        doc = json.loads(cfg_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{cfg_path} is not valid JSON ({e}).") from e
    if doc.get("format") != CHECKPOINT_FORMAT or doc.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{cfg_path} is not a {CHECKPOINT_FORMAT} v{CHECKPOINT_VERSION} config "
            f"(format={doc.get('format')!r}, version={doc.get('version')!r})."
        )
    for name in (MODEL_FILE, TEXT_FILE):
        if not (directory / name).is_file():
            raise CheckpointError(f"{directory / name} is missing; the checkpoint is incomplete.")
    library = SkillLibrary.from_dict(_require(doc, "skill_library", cfg_path))
    if library.sha256() != _require(doc, "skill_library_sha256", cfg_path):
        raise CheckpointError(
            f"{cfg_path}: the stored skill library does not match its sha256; the config was edited."
        )
    sha = file_sha256(directory / MODEL_FILE)
    if doc.get("model_sha256") not in (None, sha):
        raise CheckpointError(
            f"{directory / MODEL_FILE} does not match the sha256 in {CONFIG_FILE}; it is corrupt."
        )
    vision = EncoderSpec(**_require(doc, "vision_encoder", cfg_path))
    text = EncoderSpec(**_require(doc, "text_encoder", cfg_path))
    temporal = TemporalConfig(**_require(doc, "temporal", cfg_path))
    camera_key = _require(doc, "camera_key", cfg_path)
    n_cams = len(split_camera_key(camera_key))
    if temporal.input_dim != vision.dim * n_cams or temporal.text_dim != text.dim:
        raise CheckpointMismatchError(
            f"{cfg_path}: the temporal module takes {temporal.input_dim}-d input and emits {temporal.text_dim}-d, "
            f"but the encoders are {vision.dim}-d ({vision.id}, x {n_cams} camera(s)) and {text.dim}-d "
            f"({text.id})."
        )
    state_keys = doc.get("state_keys")  # absent in checkpoints written before the state stream
    if bool(state_keys) != bool(temporal.state_dim):
        raise CheckpointMismatchError(
            f"{cfg_path}: state_keys={state_keys!r} but the temporal module takes {temporal.state_dim} state "
            "features; the config was edited."
        )
    text_emb = load_file(str(directory / TEXT_FILE))["text_embeddings"]
    if tuple(text_emb.shape) != (len(library), text.dim):
        raise CheckpointError(
            f"{directory / TEXT_FILE} holds {tuple(text_emb.shape)} embeddings; expected "
            f"({len(library)}, {text.dim}) for the library and text encoder of {CONFIG_FILE}."
        )
    sampling_doc = _require(doc, "sampling", cfg_path)
    refiner = dict(doc.get("refiner") or {})
    if refiner and not (directory / REFINER_FILE).is_file():
        raise CheckpointError(
            f"{CONFIG_FILE} names an offline refiner but {directory / REFINER_FILE} is missing; the "
            "checkpoint is incomplete."
        )
    ckpt = KisaCheckpoint(
        vision=vision,
        text=text,
        camera_key=camera_key,
        library=library,
        temporal=temporal,
        loss=LossConfig(**_require(doc, "loss", cfg_path)),
        peak=PeakConfig(**_require(doc, "peak", cfg_path)),
        sampling=FrameSampling(**sampling_doc),
        state_dict=load_file(str(directory / MODEL_FILE)),
        text_embeddings=text_emb,
        step=int(doc.get("step", 0)),
        train=dict(doc.get("train", {})),
        peak_selection=dict(doc.get("peak_selection", {})),
        chain_alignment=dict(doc.get("chain_alignment", {})),
        sha256=sha,
        state_keys=state_keys or None,
        state_stats=doc.get("state_stats"),
        refiner=refiner,
        refiner_state_dict=load_file(str(directory / REFINER_FILE)) if refiner else None,
    )
    if with_optimizer:
        opt_path, meta_path = directory / OPTIMIZER_FILE, directory / OPTIMIZER_JSON
        if not opt_path.is_file() or not meta_path.is_file():
            raise CheckpointError(
                f"{directory} has no optimizer state ({OPTIMIZER_FILE}); it cannot be resumed. Start a new "
                "run (resume=false) or point at a checkpoint written during training."
            )
        tensors = load_file(str(opt_path))
        ckpt.optimizer_state = _unflatten_optimizer(
            tensors, json.loads(meta_path.read_text(encoding="utf-8"))
        )
        ckpt.rng_state = {k: v for k, v in tensors.items() if k.startswith("rng.")}
    return ckpt
