"""Shared, session-scoped real backbones and a tiny real LeRobot dataset for the encoder tests.

Loading MiniLM imports transformers (~10-15 s), so each backbone is built once per session.
"""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def efficientnet():
    from kisa_lerobot.encoders import make_vision_encoder

    return make_vision_encoder("efficientnet-lite0", image_size=64)


@pytest.fixture(scope="session")
def minilm():
    from kisa_lerobot.encoders import make_text_encoder

    return make_text_encoder("minilm")


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory):
    """(dataset, annotations, library): 3 episodes of 25 / 24 / 26 frames, 48x64 lossless PNG frames.

    PNG-in-parquet instead of AV1 video keeps the setup well under a second (video encoding costs
    tens of seconds on a busy 2-core machine); video decoding is covered by the data layer's tests.
    """
    from kisa_lerobot.data.synthetic import make_synthetic_dataset

    return make_synthetic_dataset(tmp_path_factory.mktemp("synthetic") / "ds", seed=0, use_videos=False)


@pytest.fixture
def rng():
    return np.random.default_rng(0)
