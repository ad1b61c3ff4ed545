"""Run a frozen torch backbone through ONNX Runtime or OpenVINO on the CPU.

The vision encoder is the cost of embedding a dataset, and eager PyTorch runs EfficientNet's
depthwise convolutions slowly on a CPU; an inference runtime executing the same graph gives the same
features several times faster (``benchmarks/bench_encoders.py`` measures both and the per-frame
cosine to torch; the tests hold it at >= 0.9999). The backbone is exported to ONNX once per weights
and input size and kept in a model cache folder (``KISA_LEROBOT_MODEL_CACHE``, default
``~/.cache/kisa_lerobot/models``), written atomically, so later runs only load it.

Backends: ``torch`` (eager, any device), ``onnxruntime`` (the default on the CPU; needs
``onnxruntime`` and, for the one-time export, ``onnx``), ``openvino`` (optional, ``pip install
openvino``; reads the same ONNX file). ``auto`` = onnxruntime on the CPU when it is installed, else
torch with a warning (both are dependencies, so a missing one means an out-of-date environment).
The backend is a runtime choice, not part of an encoder's identity: the features agree with
torch's, so caches and checkpoints stay interchangeable.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

BACKENDS = ("auto", "torch", "onnxruntime", "openvino")
MODEL_CACHE_ENV = "KISA_LEROBOT_MODEL_CACHE"
ONNX_OPSET = 17


def model_cache_dir() -> Path:
    """Where exported ONNX graphs are kept (``$KISA_LEROBOT_MODEL_CACHE`` or ~/.cache/kisa_lerobot/models)."""
    root = os.environ.get(MODEL_CACHE_ENV)
    return Path(root) if root else Path.home() / ".cache" / "kisa_lerobot" / "models"


def _installed(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def resolve_backend(backend: str, device: torch.device | str) -> str:
    """The concrete backend for ``backend`` on ``device`` (see the module docstring)."""
    if backend not in BACKENDS:
        raise ValueError(f"Unknown encoder backend {backend!r}; choose one of {list(BACKENDS)}.")
    cpu = torch.device(device).type == "cpu"
    if backend == "auto":
        if not cpu:
            return "torch"
        missing = [m for m in ("onnxruntime", "onnx") if not _installed(m)]
        if missing:  # both are dependencies of the package: an environment out of date with uv.lock
            warnings.warn(
                f"{' and '.join(missing)} not installed: the vision encoder falls back to eager torch "
                "(the same features, several times slower on a CPU); run `uv sync` (or pip install "
                f"{' '.join(missing)}).",
                stacklevel=2,
            )
            return "torch"
        return "onnxruntime"
    if backend != "torch":
        if not cpu:
            raise ValueError(
                f"Encoder backend {backend!r} runs on the CPU only; use backend='torch' for device {device}."
            )
        needs = ["onnxruntime", "onnx"] if backend == "onnxruntime" else ["openvino", "onnx"]
        missing = [m for m in needs if not _installed(m)]
        if missing:
            raise ImportError(
                f"Encoder backend {backend!r} needs {' and '.join(missing)}: pip install {' '.join(missing)} "
                "(or use backend='torch')."
            )
    return backend


def export_onnx(module: torch.nn.Module, input_shape: tuple[int, ...], path: Path) -> Path:
    """Export ``module`` (input [B, *input_shape], dynamic batch) to ``path`` unless it exists;
    written beside and renamed, so a concurrent or interrupted export never leaves half a file."""
    path = Path(path)
    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=".onnx", dir=path.parent)
    os.close(fd)
    try:
        # the TorchScript exporter warns that it is deprecated and about Slice constant folding; the
        # graph it writes is the one the agreement test checks, so its warnings are noise to a user
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", (UserWarning, DeprecationWarning))
            torch.onnx.export(
                module.eval(),
                torch.zeros(2, *input_shape),
                tmp,
                input_names=["x"],
                output_names=["features"],
                dynamic_axes={"x": {0: "batch"}, "features": {0: "batch"}},
                opset_version=ONNX_OPSET,
                dynamo=False,  # the TorchScript exporter: no onnxscript, deterministic graph
            )
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


class RuntimeBackbone:
    """A frozen torch module executed by ONNX Runtime or OpenVINO: float [B, *input_shape] -> [B, D].

    ``key`` names the exported file (it must identify the weights and the input size); ``threads``
    defaults to torch's current intra-op thread count, so ``--torch_threads`` limits it too."""

    def __init__(
        self,
        module: torch.nn.Module,
        input_shape: tuple[int, ...],
        key: str,
        backend: str,
        threads: int | None = None,
    ):
        if backend not in ("onnxruntime", "openvino"):
            raise ValueError(f"RuntimeBackbone runs onnxruntime or openvino, not {backend!r}.")
        self.backend = backend
        self.threads = int(threads or torch.get_num_threads())
        self.path = export_onnx(module, tuple(input_shape), model_cache_dir() / f"{key}.onnx")
        if backend == "onnxruntime":
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = self.threads
            opts.inter_op_num_threads = 1
            # no busy-waiting between calls: the CPU is shared with decoding and other jobs
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
            opts.log_severity_level = 3
            self._session = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        else:
            import openvino as ov

            core = ov.Core()
            self._compiled = core.compile_model(
                core.read_model(str(self.path)),
                "CPU",
                {"INFERENCE_NUM_THREADS": self.threads, "INFERENCE_PRECISION_HINT": "f32"},
            )

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        arr = np.ascontiguousarray(x.detach().cpu().numpy(), dtype=np.float32)
        if self.backend == "onnxruntime":
            out = self._session.run(None, {"x": arr})[0]
        else:
            out = self._compiled(arr)[0]
        return torch.from_numpy(np.asarray(out))
