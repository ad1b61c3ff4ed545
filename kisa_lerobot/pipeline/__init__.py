"""KISA end to end: training loop, checkpoints, the annotator, the evaluation harness and plots.

The thin command-line entry points (``kisa_lerobot.commands``: train, annotate, evaluate) only parse a
config and call into this package, so everything here is importable and testable from Python.
Heavy libraries (LeRobot, transformers) are imported by the functions that need them.
"""

from kisa_lerobot.pipeline.annotator import KisaAnnotator, VideoAnnotation
from kisa_lerobot.pipeline.checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    KisaCheckpoint,
    SkillLibraryMismatchError,
    load_checkpoint,
    save_checkpoint,
)

__all__ = [
    "CheckpointError",
    "CheckpointMismatchError",
    "KisaAnnotator",
    "KisaCheckpoint",
    "SkillLibraryMismatchError",
    "VideoAnnotation",
    "load_checkpoint",
    "save_checkpoint",
]
