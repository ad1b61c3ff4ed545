"""Frame-embedding throughput: EfficientNet-Lite0 through eager torch (contiguous and channels-last),
ONNX Runtime and OpenVINO, at several thread counts and batch sizes, on real Playtable frames; the
per-frame cosine of each to torch; what embedding the frames while a demo is generated (already in
memory) saves against encoding them to AV1 and decoding them again; and MiniLM texts/s.

    uv run --group bench python benchmarks/bench_encoders.py [--frames 128] [--repeats 5] \
        [--sizes 112] [--threads 1 2] [--batches 16 64]

(``--group bench`` installs OpenVINO; without it that row is skipped.) Every configuration is timed
in the same process, interleaved round by round, so a busy machine slows all of them alike; each figure
is the median over ``--repeats`` rounds of wall frames/s and of frames per CPU-second (process CPU
time over all threads: the fair figure on a shared machine). The ``speedup`` column divides by the
torch row of the same thread count. The default backend (``kisa_lerobot/encoders/runtime.py``) is the
fastest one whose every frame matches torch to cosine >= 0.9999.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def playtable_frames(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` static (128 px) and gripper (84 px) frames of a Playtable scene under random actions."""
    from kisa_lerobot.sim.playtable.env import PlaytableEnv

    env = PlaytableEnv(static_size=128, gripper_camera=True)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    static, gripper = [], []
    while len(static) < n:
        static.append(obs["pixels"]["static"])
        gripper.append(obs["pixels"]["gripper"])
        obs, *_ = env.step(rng.uniform(-1, 1, 7))
    env.close()
    return np.stack(static), np.stack(gripper)


def timed(fn) -> tuple[float, float, object]:
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return time.perf_counter() - w, time.process_time() - c, out


class ChannelsLastTorch:
    """The torch path with the network and its input in channels-last memory format."""

    def __init__(self, enc):
        self.enc = enc
        self.model = enc.pooled.to(memory_format=torch.channels_last)

    def encode_frames(self, frames: np.ndarray, batch_size: int) -> torch.Tensor:
        from kisa_lerobot.encoders.base import resize_frames

        out = []
        with torch.no_grad():
            for s in range(0, len(frames), batch_size):
                x = torch.from_numpy(frames[s : s + batch_size]).permute(0, 3, 1, 2).float()
                x = ((resize_frames(x, self.enc.image_size) - 127.0) / 128.0).contiguous(
                    memory_format=torch.channels_last
                )
                out.append(self.model(x))
        return torch.cat(out)


def encoder_table(
    frames: np.ndarray, size: int, threads: list[int], batches: list[int], repeats: int
) -> None:
    from kisa_lerobot.encoders import make_vision_encoder

    backends = ["torch", "torch-channels-last", "onnxruntime"]
    if importlib.util.find_spec("openvino") is not None:
        backends.append("openvino")
    else:
        print("(openvino not installed: uv run --group bench ... adds its rows)")
    configs = []  # (label, threads, batch, encoder)
    for t in threads:
        torch.set_num_threads(t)  # runtime backends read it when their session is built
        for b in batches:
            for name in backends:
                if name == "torch-channels-last":
                    enc = ChannelsLastTorch(
                        make_vision_encoder("efficientnet-lite0", image_size=size, backend="torch")
                    )
                else:
                    enc = make_vision_encoder("efficientnet-lite0", image_size=size, backend=name)
                    enc.encode_frames(frames[:2])  # export / compile once, outside the timing
                configs.append((name, t, b, enc))
    ref = make_vision_encoder("efficientnet-lite0", image_size=size, backend="torch")
    torch.set_num_threads(max(threads))
    want = ref.encode_frames(frames)
    walls = {i: [] for i in range(len(configs))}
    cpus = {i: [] for i in range(len(configs))}
    cos = {}
    for _ in range(repeats + 1):  # round 0 warms up every configuration
        for i, (_, t, b, enc) in enumerate(configs):
            torch.set_num_threads(t)
            w, c, got = timed(lambda enc=enc, b=b: enc.encode_frames(frames, batch_size=b))
            walls[i].append(w)
            cpus[i].append(c)
            cos[i] = float(torch.nn.functional.cosine_similarity(got, want, dim=-1).min())
    print(f"\nEfficientNet-Lite0 at {size} px, {len(frames)} Playtable frames per call {frames.shape[1:3]}")
    print(
        f"{'backend':<20} {'threads':>7} {'batch':>5} {'frames/s':>9} {'frames/CPU-s':>12} {'speedup':>8} {'min cos':>10}"
    )
    base = {}
    for i, (name, t, b, _) in enumerate(configs):
        fps = len(frames) / statistics.median(walls[i][1:])
        fpc = len(frames) / statistics.median(cpus[i][1:])
        if name == "torch":
            base[(t, b)] = fps
        print(
            f"{name:<20} {t:>7} {b:>5} {fps:>9.1f} {fpc:>12.1f} {fps / base[(t, b)]:>7.2f}x {cos[i]:>10.6f}"
        )


def in_memory_vs_decoded(static: np.ndarray, size: int, repeats: int) -> None:
    """What embedding during generation saves: AV1 encoding is paid by the dataset anyway, so the
    saving is one decode of the frames; also how far decoded frames' embeddings drift (lossy video)."""
    from lerobot.configs.video import RGBEncoderConfig
    from lerobot.datasets.video_utils import decode_video_frames_pyav

    from kisa_lerobot.encoders import make_vision_encoder
    from kisa_lerobot.sim.playtable.demos import VIDEO_CODECS, VIDEO_GOP, encode_video

    fps = 15
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "static.mp4"
        encode_video(list(static), path, fps, RGBEncoderConfig(g=VIDEO_GOP, **VIDEO_CODECS["libsvtav1"]))
        stamps = [i / fps for i in range(len(static))]
        walls, cpus = [], []
        for _ in range(repeats):
            w, c, dec = timed(lambda: decode_video_frames_pyav(path, stamps, 1e-4, return_uint8=True))
            walls.append(w)
            cpus.append(c)
        decoded = dec.permute(0, 2, 3, 1).numpy()
    enc = make_vision_encoder("efficientnet-lite0", image_size=size)
    enc.encode_frames(static[:2])  # session built outside the timing
    w_enc, c_enc, raw = timed(lambda: enc.encode_frames(static))
    cos = torch.nn.functional.cosine_similarity(raw, enc.encode_frames(decoded), dim=-1)
    n = len(static)
    print(f"\nEmbedding while generating ({n} static frames, {enc.backend} at {size} px)")
    print(
        f"  decoding the AV1 video again: {1e3 * statistics.median(walls) / n:.2f} ms/frame wall, "
        f"{1e3 * statistics.median(cpus) / n:.2f} ms CPU  (saved by embedding in memory)"
    )
    print(
        f"  the encoder itself:           {1e3 * w_enc / n:.2f} ms/frame wall, {1e3 * c_enc / n:.2f} ms CPU"
    )
    print(
        f"  cosine of in-memory vs decoded frames' embeddings: min {float(cos.min()):.4f}, "
        f"median {float(cos.median()):.4f} (the video is lossy: training on in-memory frames would see "
        "other inputs than annotating the dataset)"
    )


def text_table(threads: list[int], repeats: int, n_texts: int = 34) -> None:
    from kisa_lerobot.encoders import make_text_encoder

    enc = make_text_encoder("minilm")
    texts = [f"pick up the block number {i} and place it in the drawer" for i in range(n_texts)]
    print(f"\n{'MiniLM':<20} {'threads':>7} {'texts/s':>9}")
    for t in threads:
        torch.set_num_threads(t)
        enc.encode_texts(texts)
        walls = [timed(lambda: enc.encode_texts(texts))[0] for _ in range(repeats)]
        print(f"{enc.name[:20]:<20} {t:>7} {n_texts / statistics.median(walls):>9.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=128, help="frames per timed call")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--sizes", type=int, nargs="+", default=[112])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batches", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--skip_text", action="store_true")
    args = parser.parse_args()

    static, gripper = playtable_frames(args.frames)
    print(
        f"torch {torch.__version__}; Playtable frames: static {static.shape[1:3]}, gripper {gripper.shape[1:3]}"
    )
    for size in args.sizes:
        encoder_table(static, size, args.threads, args.batches, args.repeats)
    torch.set_num_threads(max(args.threads))
    in_memory_vs_decoded(static, args.sizes[0], args.repeats)
    if not args.skip_text:
        text_table(args.threads, args.repeats)


if __name__ == "__main__":
    main()
