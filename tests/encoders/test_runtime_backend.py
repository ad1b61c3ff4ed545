"""The default CPU executor (ONNX Runtime) gives the features of eager torch on real Playtable frames."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from kisa_lerobot.encoders import make_vision_encoder
from kisa_lerobot.encoders.runtime import MODEL_CACHE_ENV, resolve_backend


@pytest.fixture(scope="module")
def playtable_frames():
    """Static and gripper frames of a Playtable scene under random actions (what the demos record)."""
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=128, gripper_camera=True)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    frames = []
    for _ in range(6):
        frames += [obs["pixels"]["static"], obs["pixels"]["gripper"]]
        for _ in range(3):
            obs, *_ = env.step(rng.uniform(-1, 1, 7))
    env.close()
    static = np.stack(frames[0::2])
    gripper = np.stack(frames[1::2])
    return static, gripper


def test_onnxruntime_matches_torch_per_frame_and_reuses_its_export(playtable_frames, tmp_path, monkeypatch):
    monkeypatch.setenv(MODEL_CACHE_ENV, str(tmp_path / "models"))
    static, gripper = playtable_frames
    ref = make_vision_encoder("efficientnet-lite0", image_size=64, backend="torch")
    fast = make_vision_encoder("efficientnet-lite0", image_size=64, backend="onnxruntime")
    assert fast.backend == "onnxruntime" and fast.name == ref.name  # same features, same cache identity
    for frames in (static, gripper):
        a = ref.encode_frames(frames)
        b = fast.encode_frames(frames, batch_size=5)  # a dynamic batch: 5 + 1 frames
        cos = torch.nn.functional.cosine_similarity(a, b, dim=-1)
        assert a.shape == b.shape == (len(frames), 1280)
        assert float(cos.min()) >= 0.9999, cos
    # the frames differ from each other far more than the two executors do
    assert float(torch.nn.functional.cosine_similarity(a[0], a[-1], dim=0)) < 0.99
    exported = sorted((tmp_path / "models").glob("*.onnx"))
    assert [p.name for p in exported] == ["efficientnet-lite0-imagenet-57934424-64px.onnx"]
    stamp = exported[0].stat().st_mtime_ns
    again = make_vision_encoder("efficientnet-lite0", image_size=64, backend="onnxruntime")
    torch.testing.assert_close(again.encode_frames(static[:2]), fast.encode_frames(static[:2]))
    assert exported[0].stat().st_mtime_ns == stamp  # loaded, not exported again
    assert not list((tmp_path / "models").glob(".*"))  # no temporary file left behind


def test_backend_choice_and_errors():
    assert resolve_backend("auto", "cpu") == "onnxruntime"
    assert resolve_backend("auto", "cuda") == "torch"
    assert make_vision_encoder("efficientnet-lite0", image_size=64).backend == "onnxruntime"
    with pytest.raises(ValueError, match="Unknown encoder backend 'tensorrt'"):
        make_vision_encoder("efficientnet-lite0", image_size=64, backend="tensorrt")
    with pytest.raises(ValueError, match="runs on the CPU only; use backend='torch'"):
        resolve_backend("onnxruntime", "cuda")


def test_auto_backend_warns_when_the_runtime_is_missing(monkeypatch):
    """An environment out of date with uv.lock (no onnxruntime) still embeds, through torch, and says so."""
    import kisa_lerobot.encoders.runtime as runtime

    real = runtime._installed
    monkeypatch.setattr(runtime, "_installed", lambda m: m != "onnxruntime" and real(m))
    with pytest.warns(UserWarning, match="onnxruntime not installed.*run `uv sync`"):
        assert resolve_backend("auto", "cpu") == "torch"
