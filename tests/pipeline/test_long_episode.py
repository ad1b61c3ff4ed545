"""A 20,000-frame episode: the frames kisa-annotate encodes are decoded a few batches at a time, so
memory does not grow with the episode (LeRobot's decoder holds every decoded frame and a
query-by-frame distance matrix: gigabytes at this length)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FRAMES = 20_000
STRIDE = 50
CAMERA = "observation.images.static"
CHILD = r"""
import json, resource, sys
from kisa_lerobot.data import open_dataset
from kisa_lerobot.encoders import make_vision_encoder
from kisa_lerobot.encoders.embed import embed_dataset_episodes
from kisa_lerobot.encoders.sampling import FrameSampling

ds = open_dataset(root=sys.argv[1])
encoder = make_vision_encoder("efficientnet-lite0", image_size=32)
sampling = FrameSampling(stride=int(sys.argv[2]))
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
before = rss()
(e, indices, emb), = embed_dataset_episodes(ds, encoder, "observation.images.static", sampling, progress=False)
print(json.dumps({"frames": int(indices[-1]) + 1, "encoded": len(indices), "rows": emb.shape[0],
                  "grew_mb": rss() - before}))
"""


@pytest.fixture(scope="module")
def long_episode(tmp_path_factory) -> Path:
    """One Playtable-format episode of FRAMES frames (32 px), written by the demo writer.

    h264, not the demos' default AV1: on a loaded CI host SVT-AV1 3.0 once logged "The head in rc
    paramqueue is not empty" on this episode and emitted a packet 2047 frames back, which the mp4
    muxer refused. A Playtable episode of 5 tasks is at most 900 frames; the decoder under test
    reads both codecs through the same PyAV path."""
    from kisa_lerobot.sim.playtable.demos import DemoConfig, EpisodeRecord, _write_shard
    from kisa_lerobot.sim.playtable.state import SymbolicState

    ramp = np.linspace(0, 255, FRAMES).astype(np.uint8)
    record = EpisodeRecord(
        seed=0,
        initial_state=SymbolicState(),
        tasks=["open_drawer"],
        instructions=["open the drawer"],
        eval_overlap=0,
        scene={},
        keyframes=[FRAMES - 1],
        static=np.broadcast_to(ramp[:, None, None, None], (FRAMES, 32, 32, 3)),
        gripper=None,
        state=np.zeros((FRAMES, 8), dtype=np.float32),
        environment_state=np.zeros((FRAMES, 24), dtype=np.float32),
        action=np.zeros((FRAMES, 7), dtype=np.float32),
    )
    root = tmp_path_factory.mktemp("long") / "source"
    _write_shard([record], DemoConfig(static_size=32, gripper_camera=False, video_codec="h264"), root)
    return root


def test_a_20000_frame_episode_streams_in_flat_memory(long_episode):
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(long_episode), str(STRIDE)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["frames"] == FRAMES and out["encoded"] == out["rows"] == len(range(0, FRAMES, STRIDE)) + 1
    # the episode's 32 px frames alone are 61 MB; the old path held them all and a 3.2 GB distance matrix
    assert out["grew_mb"] < 100, out
