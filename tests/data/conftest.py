"""Fixtures of the dataset-layer tests: one real synthetic video dataset and its annotated copy,
built once per session (video encoding is the slow part) and only ever read by the tests."""

from pathlib import Path

import pytest

from kisa_lerobot.data.synthetic import make_synthetic_dataset
from kisa_lerobot.data.writer import default_provenance, write_annotated_dataset


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory):
    """(dataset, ground truth, library, root) of a 3-episode, 1-camera video dataset."""
    root = tmp_path_factory.mktemp("synthetic") / "source"
    dataset, truth, library = make_synthetic_dataset(root, num_episodes=3, seed=0)
    return dataset, truth, library, root


@pytest.fixture(scope="session")
def annotated_root(synthetic, tmp_path_factory) -> Path:
    """The synthetic dataset written with its ground truth."""
    dataset, truth, library, _ = synthetic
    out = tmp_path_factory.mktemp("annotated") / "ds"
    return write_annotated_dataset(
        dataset,
        truth,
        library,
        out,
        repo_id="local/synthetic_annotated",
        provenance=default_provenance(
            annotator="ground_truth", checkpoint_sha256="ab" * 32, parameters={"k": 1}
        ),
    )
