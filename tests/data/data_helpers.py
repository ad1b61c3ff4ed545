"""Helpers shared by the dataset-layer tests (a uniquely named module: every test folder has its own
conftest.py, so ``from conftest import ...`` would be ambiguous)."""

import hashlib
from pathlib import Path

from kisa_lerobot.data.annotation import EpisodeAnnotation

CAMERA = "observation.images.top"


def tree_checksums(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root``, by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def mixed_annotations(truth: dict[int, EpisodeAnnotation]) -> dict[int, EpisodeAnnotation]:
    """Annotations unlike the ground truth, with an unknown (-1) segment, two adjacent segments of the
    same skill, a last keyframe before the last frame, and non-trivial confidences."""
    out = {}
    for e, gt in truth.items():
        n = gt.length
        kf = [4, 9, n - 3]
        conf = [0.25 + 0.5 * (i % 7) / 7 for i in range(n)]
        out[e] = EpisodeAnnotation.from_keyframes(
            e, n, kf, [e % 4, -1 if e == 1 else e % 4, 3], confidence=conf
        )
    return out
