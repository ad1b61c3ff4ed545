"""Reading LeRobot v3 datasets episode by episode.

Annotators look at whole episodes (one forward pass per episode), so we decode each episode's video
once, in one pass, instead of going through ``__getitem__`` frame by frame (which seeks and decodes
around every single frame). Decoding always uses PyAV: torchcodec is not usable everywhere this
project runs.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kisa_lerobot.cli import UserError

VIDEO_BACKEND = "pyav"


class CameraKeyError(UserError, KeyError):
    """The requested camera is not in the dataset; the message lists the cameras it has."""

    def __str__(self) -> str:  # KeyError quotes its argument; show the message as written
        return str(self.args[0]) if self.args else ""


class DatasetNotFoundError(UserError, FileNotFoundError):
    """Neither a local dataset root nor a usable repo id was given."""


@dataclass
class EpisodeData:
    """Everything an annotator needs from one episode, as numpy arrays.

    ``frames``: uint8 [T, H, W, 3] of the chosen camera (None when no camera was asked for);
    ``state`` / ``action``: float arrays [T, D] (None when the dataset has no such feature);
    ``timestamps``: float32 [T] exactly as stored (query language rows with these);
    ``task``: the episode's task string (its first frame's task).
    """

    episode_index: int
    frames: np.ndarray | None
    state: np.ndarray | None
    action: np.ndarray | None
    task: str
    timestamps: np.ndarray
    length: int


def read_local_info(root: str | Path) -> dict:
    """``meta/info.json`` of a local dataset, read as JSON without LeRobot: cheap enough for a command
    to check its inputs (root, camera keys) before it loads any model."""
    path = Path(root) / "meta" / "info.json"
    if not path.is_file():
        raise DatasetNotFoundError(
            f"{Path(root)} is not a LeRobot dataset (no meta/info.json); pass the folder that contains "
            "meta/, data/ and videos/, or a hub repo id without root."
        )
    return json.loads(path.read_text(encoding="utf-8"))


def local_camera_keys(root: str | Path) -> list[str]:
    """Camera features (video or image) declared in a local dataset's ``meta/info.json``."""
    features = read_local_info(root).get("features", {})
    return [k for k, f in features.items() if f.get("dtype") in ("video", "image")]


def open_dataset(repo_id: str | None = None, root: str | Path | None = None, **kw):
    """Open a LeRobot dataset from a local ``root`` (offline) or from a hub ``repo_id``.

    With ``root`` pointing at an existing dataset nothing is downloaded. A ``root`` that holds no
    dataset raises ``DatasetNotFoundError`` instead of letting LeRobot create the folder and try the
    hub. Extra keyword arguments go to ``LeRobotDataset``; ``video_backend`` is always ``"pyav"``.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if kw.pop("video_backend", VIDEO_BACKEND) != VIDEO_BACKEND:
        raise ValueError("kisa-lerobot decodes videos with PyAV only; drop the video_backend argument.")
    if root is not None:
        root = Path(root)
        read_local_info(root)  # DatasetNotFoundError instead of LeRobot creating the folder
        if repo_id is None:
            repo_id = f"local/{root.name}"
    elif repo_id is None:
        raise DatasetNotFoundError("Give a hub repo_id, a local root, or both.")
    return LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND, **kw)


def camera_keys(dataset) -> list[str]:
    """Camera features of the dataset (video or image), in declaration order."""
    return list(dataset.meta.camera_keys)


def episode_task(dataset, episode_index: int) -> str:
    """The one task string of an episode (``meta.episodes[e]["tasks"]``); an error if it has several."""
    tasks = list(dataset.meta.episodes[int(episode_index)]["tasks"])
    if len(tasks) != 1:
        raise ValueError(
            f"Episode {episode_index} of {dataset.repo_id} has {len(tasks)} task strings {tasks}; aligning "
            "to the task needs exactly one per episode (the chain of its subtasks)."
        )
    return str(tasks[0])


def _check_camera(dataset, camera_key: str) -> None:
    keys = camera_keys(dataset)
    if camera_key not in keys:
        raise CameraKeyError(
            f"Camera {camera_key!r} is not in dataset {dataset.repo_id}; available camera keys: {keys}. "
            "Pass one of them (e.g. --camera_key=" + (keys[0] if keys else "<none>") + ")."
        )


def _resize(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Area-preserving (antialiased bilinear) resize of uint8 [T, H, W, 3] to ``size`` = (H, W)."""
    import torch
    import torch.nn.functional as F
    from einops import rearrange

    if tuple(frames.shape[1:3]) == tuple(size):
        return frames
    x = rearrange(torch.from_numpy(frames), "t h w c -> t c h w").float()
    y = F.interpolate(x, size=tuple(size), mode="bilinear", antialias=True, align_corners=False)
    y = y.round_().clamp_(0, 255).to(torch.uint8)
    return rearrange(y, "t c h w -> t h w c").numpy()


def _decode_video_episode(dataset, ep_idx: int, camera_key: str, timestamps: np.ndarray) -> np.ndarray:
    """All frames of one episode from its (possibly shared) video file, one seek + one decoding pass."""
    from einops import rearrange
    from lerobot.datasets.video_utils import decode_video_frames_pyav

    ep = dataset.meta.episodes[ep_idx]
    from_ts = float(ep[f"videos/{camera_key}/from_timestamp"])
    path = dataset.root / dataset.meta.get_video_file_path(ep_idx, camera_key)
    query = [from_ts + float(t) for t in timestamps]
    frames = decode_video_frames_pyav(path, query, dataset.tolerance_s, return_uint8=True)
    return rearrange(frames.numpy(), "t c h w -> t h w c")


def _image_episode(column) -> np.ndarray:
    """Frames of an image (PNG-in-parquet) camera, decoded by ``datasets`` into PIL images."""
    return np.stack([np.asarray(img.convert("RGB"), dtype=np.uint8) for img in column])


def iter_episodes(
    dataset,
    camera_key: str | None,
    resize: tuple[int, int] | None = None,
    episodes: list[int] | None = None,
) -> Iterator[EpisodeData]:
    """Yield one ``EpisodeData`` per episode (all loaded episodes, or ``episodes`` in the given order).

    ``camera_key=None`` skips decoding (state/action/timestamps only). ``resize`` = (H, W).
    """
    if camera_key is not None:
        _check_camera(dataset, camera_key)
    meta = dataset.meta
    all_eps = list(range(meta.total_episodes))
    loaded = all_eps if dataset.episodes is None else sorted(int(e) for e in dataset.episodes)
    wanted = loaded if episodes is None else [int(e) for e in episodes]
    for e in wanted:
        if e not in all_eps:
            raise IndexError(
                f"Episode {e} is not in {dataset.repo_id} (it has episodes 0..{len(all_eps) - 1})."
            )

    hf = dataset.hf_dataset
    columns = ["index", "timestamp", "task_index"] + [
        k for k in ("observation.state", "action") if k in meta.features
    ]
    numeric = hf.select_columns(columns).with_format("numpy")  # whole columns, no per-row torch transform
    is_image = camera_key is not None and meta.features[camera_key]["dtype"] == "image"
    images = hf.select_columns([camera_key]).with_format(None) if is_image else None
    for ep_idx in wanted:
        ep = meta.episodes[ep_idx]
        start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        rel = _relative_rows(dataset, start, stop)
        contiguous = rel == list(range(rel[0], rel[0] + len(rel)))
        rows = numeric[rel[0] : rel[0] + len(rel)] if contiguous else numeric[rel]
        table = {c: rows[c] for c in columns}
        if not np.array_equal(table["index"], np.arange(start, stop)):
            raise ValueError(
                f"Episode {ep_idx}: rows of {dataset.repo_id} are not in frame order; the dataset is corrupt."
            )
        timestamps = np.asarray(table["timestamp"], dtype=np.float32)
        frames = None
        if camera_key is not None:
            frames = (
                _image_episode(images.select(rel)[camera_key])
                if is_image
                else _decode_video_episode(dataset, ep_idx, camera_key, timestamps)
            )
            if resize is not None:
                frames = _resize(frames, resize)
        state = (
            np.asarray(table["observation.state"], dtype=np.float32) if "observation.state" in table else None
        )
        action = np.asarray(table["action"], dtype=np.float32) if "action" in table else None
        task_index = int(table["task_index"][0])
        task = _task_string(meta, task_index)
        yield EpisodeData(
            episode_index=ep_idx,
            frames=frames,
            state=state,
            action=action,
            task=task,
            timestamps=timestamps,
            length=stop - start,
        )


def frames_at(dataset, episode_index: int, camera_key: str, frame_indices) -> np.ndarray:
    """uint8 [K, H, W, 3]: the frames ``frame_indices`` (within the episode, ascending) of one camera,
    decoded without decoding the rest of the episode's frames into memory (a report's filmstrip)."""
    _check_camera(dataset, camera_key)
    frames = [int(f) for f in frame_indices]
    if not frames:
        return np.zeros((0, 1, 1, 3), dtype=np.uint8)
    start = int(dataset.meta.episodes[int(episode_index)]["dataset_from_index"])
    rows = [_relative_rows(dataset, start + f, start + f + 1)[0] for f in frames]
    hf = dataset.hf_dataset
    if dataset.meta.features[camera_key]["dtype"] == "image":
        return _image_episode(hf.select_columns([camera_key]).with_format(None).select(rows)[camera_key])
    stamps = hf.select_columns(["timestamp"]).with_format("numpy")[rows]["timestamp"]
    return _decode_video_episode(dataset, int(episode_index), camera_key, np.asarray(stamps, np.float32))


def _relative_rows(dataset, start: int, stop: int) -> list[int]:
    """Row positions in ``dataset.hf_dataset`` of absolute frame indices start..stop-1 (the hf
    dataset holds only the loaded episodes when ``episodes=`` was given to LeRobotDataset)."""
    mapping = getattr(dataset.reader, "_absolute_to_relative_idx", None)
    if mapping is None:
        return list(range(start, stop))
    try:
        return [mapping[i] for i in range(start, stop)]
    except KeyError:
        raise IndexError(
            f"Frames {start}..{stop - 1} are not loaded in this dataset object (it was opened with a subset "
            "of episodes); open it without episodes= or ask only for loaded episodes."
        ) from None


def _task_string(meta, task_index: int) -> str:
    """The task text of ``task_index`` (``meta.tasks`` is indexed by the text, column task_index)."""
    if meta.tasks is None:
        return ""
    match = meta.tasks.index[meta.tasks["task_index"] == task_index]
    return str(match[0]) if len(match) else ""
