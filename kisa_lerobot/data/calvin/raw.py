"""Reading CALVIN's raw dataset split, one file at a time, without unpickling arbitrary objects.

A CALVIN split folder (``task_D_D/training``, ``.../validation``) holds

- one ``episode_XXXXXXX.npz`` per FRAME, numbered by a global frame id, with ``rgb_static`` uint8
  [200, 200, 3], ``rgb_gripper`` uint8 [84, 84, 3], ``robot_obs`` [15], ``scene_obs`` [24],
  ``actions`` / ``rel_actions`` [7] (and depth / tactile images, which are not read);
- ``ep_start_end_ids.npy``: int [R, 2], the first and last (inclusive) frame id of each recording;
- ``lang_annotations/auto_lang_ann.npy``: a pickled dict whose ``info.indx`` lists the annotated
  windows as (start, end) frame ids, end inclusive, with ``language.ann`` (the sentence) and
  ``language.task`` (one of CALVIN's 34 task ids) per window (``language.emb`` is not read).

The annotation file is a pickle (``np.save`` of a dict). It is read through an unpickler that
only rebuilds numpy arrays, numpy scalars and plain containers, so a crafted file cannot run code.
Every problem is a ``CalvinFormatError`` naming the file.
"""

from __future__ import annotations

import importlib
import pickle
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from kisa_lerobot.cli import UserError

SPLITS = ("training", "validation")
EP_START_END_FILE = "ep_start_end_ids.npy"
LANG_FILE = "lang_annotations/auto_lang_ann.npy"
# key: (dtype kind(s) accepted, shape); images must be uint8, vectors any float (stored as float32)
FRAME_KEYS: dict[str, tuple[str, tuple[int, ...]]] = {
    "rgb_static": ("u1", (200, 200, 3)),
    "rgb_gripper": ("u1", (84, 84, 3)),
    "robot_obs": ("f", (15,)),
    "scene_obs": ("f", (24,)),
    "rel_actions": ("f", (7,)),
}


class CalvinFormatError(UserError, ValueError):
    """A CALVIN file is missing or malformed; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Window:
    """One annotated window of CALVIN's ``auto_lang_ann.npy``: frames ``start..end`` (inclusive,
    global frame ids) in which the task ``task`` was performed, described by ``ann``."""

    index: int  # position in the annotation file
    start: int
    end: int
    task: str
    ann: str


# ---- safe unpickling of auto_lang_ann.npy --------------------------------------------------------
_ALLOWED = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),  # bytes in pickles of protocol 2
}


class _ArrayUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) not in _ALLOWED:
            raise pickle.UnpicklingError(f"refusing to load {module}.{name}")
        if module.startswith("numpy.core."):  # written by numpy 1.x
            module = "numpy._core." + module[len("numpy.core.") :]
        return getattr(importlib.import_module(module), name)


def load_npy_object(path: Path) -> Any:
    """The object stored by ``np.save(path, obj)`` (an object array), unpickled with ``_ArrayUnpickler``;
    a plain (non-object) array is returned as read by numpy."""
    from numpy.lib import format as npy_format

    try:
        with open(path, "rb") as f:
            version = npy_format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = npy_format.read_array_header_1_0(f)
            else:
                shape, _, dtype = npy_format.read_array_header_2_0(f)
            if not dtype.hasobject:
                return np.load(path, allow_pickle=False)
            arr = _ArrayUnpickler(f).load()
    except FileNotFoundError:
        raise CalvinFormatError(f"{path} does not exist.") from None
    except (pickle.UnpicklingError, ValueError, EOFError, AttributeError, ImportError, TypeError) as e:
        raise CalvinFormatError(f"{path} is not a CALVIN annotation file ({e}).") from None
    if isinstance(arr, np.ndarray) and arr.dtype == object and arr.shape == ():
        return arr.item()
    return arr


# ---- split-level files -----------------------------------------------------------------------------
def split_dir(calvin_dir: str | Path, split: str) -> Path:
    if split not in SPLITS:
        raise CalvinFormatError(f"--split={split!r} is not one of CALVIN's splits {SPLITS}.")
    root = Path(calvin_dir).expanduser()
    path = root / split
    if not path.is_dir():
        raise CalvinFormatError(
            f"{path} is not a folder; --calvin_dir must be the folder that holds CALVIN's training/ and "
            "validation/ (e.g. calvin/dataset/task_D_D)."
        )
    return path


def read_recordings(split: Path) -> np.ndarray:
    """``ep_start_end_ids.npy`` as int64 [R, 2] (first, last frame id; inclusive), sorted."""
    path = split / EP_START_END_FILE
    if not path.is_file():
        raise CalvinFormatError(f"{path} does not exist; is {split} a CALVIN split folder?")
    try:
        ids = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise CalvinFormatError(f"{path} is not a readable .npy array ({e}).") from None
    if ids.ndim != 2 or ids.shape[1] != 2 or not np.issubdtype(ids.dtype, np.integer) or len(ids) == 0:
        raise CalvinFormatError(
            f"{path} holds a {ids.dtype} array of shape {ids.shape}; expected integer [recordings, 2]."
        )
    ids = ids.astype(np.int64)
    ids = ids[np.argsort(ids[:, 0], kind="stable")]
    if np.any(ids[:, 1] < ids[:, 0]) or np.any(ids[1:, 0] <= ids[:-1, 1]):
        raise CalvinFormatError(f"{path}: recordings must be non-empty and must not overlap.")
    return ids


def read_windows(split: Path) -> list[Window]:
    """The annotated windows of ``lang_annotations/auto_lang_ann.npy``, in file order."""
    path = split / LANG_FILE
    doc = load_npy_object(path)
    try:
        indx = doc["info"]["indx"]
        anns = list(doc["language"]["ann"])
        tasks = list(doc["language"]["task"])
    except (TypeError, KeyError, IndexError) as e:
        raise CalvinFormatError(
            f"{path} lacks {e}: expected a dict with info.indx, language.ann and language.task."
        ) from None
    if not (len(indx) == len(anns) == len(tasks)):
        raise CalvinFormatError(
            f"{path}: info.indx has {len(indx)} windows but language.ann {len(anns)} and language.task "
            f"{len(tasks)}; the three lists must be parallel."
        )
    windows = []
    for i, (bounds, ann, task) in enumerate(zip(indx, anns, tasks, strict=True)):
        try:
            start, end = (int(v) for v in bounds)
        except (TypeError, ValueError):
            raise CalvinFormatError(
                f"{path}: info.indx[{i}] = {bounds!r} is not a (start, end) pair of frame ids."
            ) from None
        if end < start:
            raise CalvinFormatError(f"{path}: window {i} ends (frame {end}) before it starts ({start}).")
        if not isinstance(ann, str) or not isinstance(task, str):
            raise CalvinFormatError(f"{path}: language.ann[{i}] / language.task[{i}] must be strings.")
        windows.append(Window(i, start, end, task, ann))
    if not windows:
        raise CalvinFormatError(f"{path} holds no annotated windows.")
    return windows


# ---- frames ----------------------------------------------------------------------------------------
_NAME = re.compile(r"^(.*?)(\d+)\.npz$")


@dataclass(frozen=True)
class FrameFiles:
    """Where frame ``i`` of a split lives: ``folder / f"{prefix}{i:0{digits}d}.npz"``."""

    folder: Path
    prefix: str
    digits: int

    @classmethod
    def detect(cls, split: Path, first_frame: int) -> FrameFiles:
        """The naming pattern (CALVIN: ``episode_`` + 7 digits), read off the file of ``first_frame``,
        else off the first ``.npz`` in the folder (as CALVIN's own ``lookup_naming_pattern``)."""
        for digits in (7, 6, 8):
            if (split / f"episode_{first_frame:0{digits}d}.npz").is_file():
                return cls(split, "episode_", digits)
        for entry in split.iterdir():
            m = _NAME.match(entry.name)
            if m:
                return cls(split, m.group(1), len(m.group(2)))
        raise CalvinFormatError(f"{split} holds no frame files (episode_XXXXXXX.npz).")

    def path(self, frame: int) -> Path:
        return self.folder / f"{self.prefix}{frame:0{self.digits}d}.npz"

    def read(self, frame: int) -> dict[str, np.ndarray]:
        """The arrays of one frame that the converter keeps, validated; vectors as float32."""
        path = self.path(frame)
        out = {}
        try:
            with np.load(path, allow_pickle=False) as npz:
                for key, (kind, shape) in FRAME_KEYS.items():
                    if key not in npz.files:
                        raise CalvinFormatError(
                            f"{path} has no {key!r} (it has {sorted(npz.files)}); CALVIN frame files hold "
                            f"{sorted(FRAME_KEYS)} among others."
                        )
                    arr = npz[key]
                    ok_dtype = arr.dtype == np.uint8 if kind == "u1" else arr.dtype.kind == "f"
                    if arr.shape != shape or not ok_dtype:
                        want = "uint8" if kind == "u1" else "float"
                        raise CalvinFormatError(
                            f"{path}: {key!r} is {arr.dtype} {arr.shape}; CALVIN stores it as {want} {shape}."
                        )
                    if kind == "f":
                        arr = arr.astype(np.float32)
                        if not np.all(np.isfinite(arr)):
                            raise CalvinFormatError(f"{path}: {key!r} contains NaN or inf.")
                    out[key] = arr
        except FileNotFoundError:
            raise CalvinFormatError(
                f"{path} is missing: frame {frame} lies inside an annotated recording of "
                f"{self.folder / EP_START_END_FILE}."
            ) from None
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as e:
            if isinstance(e, CalvinFormatError):
                raise
            raise CalvinFormatError(f"{path} is not a readable .npz file ({e}).") from None
        return out
