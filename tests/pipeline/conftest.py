"""Session fixtures of the pipeline tests: real backbones (loaded once), a small labelled synthetic
LeRobot dataset (lossless PNG frames; video decoding is covered by the data layer and the
benchmark), and one trained checkpoint that the annotation and bad-input tests share.

Kept small on purpose (the whole pipeline suite has a 2.5-minute budget on 2 cores): 64 px
EfficientNet-Lite0 features, a width-32 temporal module and a few dozen training steps.
"""

from __future__ import annotations

import pytest
import torch
from pipeline_helpers import small_train_config


@pytest.fixture(scope="session", autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def vision():
    from kisa_lerobot.encoders import make_vision_encoder

    return make_vision_encoder("efficientnet-lite0", image_size=64)


@pytest.fixture(scope="session")
def text():
    from kisa_lerobot.encoders import make_text_encoder

    return make_text_encoder("minilm")


@pytest.fixture(scope="session")
def labelled(tmp_path_factory):
    """(source dataset, its ground-truth annotations, library, labelled copy root): 8 episodes."""
    from kisa_lerobot.data import make_synthetic_dataset, write_annotated_dataset
    from kisa_lerobot.data.writer import default_provenance

    root = tmp_path_factory.mktemp("pipeline")
    source, truth, library = make_synthetic_dataset(
        root / "source", num_episodes=8, segment_lengths=None, use_videos=False, seed=3, image_size=(48, 48)
    )
    labelled_root = write_annotated_dataset(
        source, truth, library, root / "labelled", provenance=default_provenance(annotator="ground_truth")
    )
    return source, truth, library, labelled_root


@pytest.fixture(scope="session")
def trained(labelled, vision, text, tmp_path_factory):
    """A checkpoint folder trained on the labelled synthetic dataset, and its TrainResult."""
    from kisa_lerobot.pipeline.training import run_training

    root = tmp_path_factory.mktemp("trained")
    cfg = small_train_config(labelled[3], root / "ckpt", root / "cache", steps=40)
    result = run_training(cfg, vision, text)
    return root / "ckpt", result, cfg
