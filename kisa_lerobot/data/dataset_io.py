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


class VideoDecodeError(UserError, RuntimeError):
    """An episode's video is truncated, corrupt, or holds fewer frames than the episode."""


class MissingVideoError(UserError, FileNotFoundError):
    """An episode has no video for a camera the dataset declares."""


class StorageFormatError(UserError, ValueError):
    """The dataset is stored in a format other than LeRobot's default parquet + mp4 layout."""


DEFAULT_STORAGE_FORMAT = "lerobot"  # LeRobot's name for its parquet layout (an absent key means it too)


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
    info = json.loads(path.read_text(encoding="utf-8"))
    check_storage_format(info, path)
    return info


def check_storage_format(info: dict, where: str | Path) -> None:
    """Refuse a dataset whose ``info.json`` names another storage format (LeRobot 0.7's optional
    ``"lance"`` tables): our readers glob ``data/*/*.parquet``, which such a dataset does not have,
    and LeRobot 0.6 would silently drop the key and misread it."""
    fmt = info.get("storage_format")
    if fmt not in (None, DEFAULT_STORAGE_FORMAT):
        raise StorageFormatError(
            f"{where} declares storage_format {fmt!r}; kisa-lerobot reads LeRobot's default parquet layout "
            f"only (storage_format {DEFAULT_STORAGE_FORMAT!r}): export the dataset to that layout and pass the copy."
        )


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
    dataset = LeRobotDataset(repo_id, root=root, video_backend=VIDEO_BACKEND, **kw)
    if root is None:  # downloaded from the hub: its info.json is only on disk now
        read_local_info(dataset.root)
    return dataset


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


def _video_of(dataset, ep_idx: int, camera_key: str) -> tuple[Path, float]:
    """(video file, the episode's start in it) of one camera, or ``MissingVideoError``."""
    ep = dataset.meta.episodes[ep_idx]
    from_ts = ep.get(f"videos/{camera_key}/from_timestamp")
    try:
        path = dataset.root / dataset.meta.get_video_file_path(ep_idx, camera_key)
        missing = from_ts is None or not np.isfinite(float(from_ts)) or not path.is_file()
    except (KeyError, TypeError, ValueError):
        missing, path = True, None
    if missing:
        raise MissingVideoError(
            f"Episode {ep_idx} of {dataset.repo_id} has no {camera_key!r} video"
            + (f" ({path} is missing)" if path is not None and not path.is_file() else " in meta/episodes")
            + "; pass --episodes without it, or a camera every episode has (--camera_key)."
        )
    return path, float(from_ts)


def iter_video_frames(path: Path, query: list[float], tolerance_s: float, what: str) -> Iterator[np.ndarray]:
    """The frame nearest each query timestamp (ascending, seconds), in one seek and one decoding pass.

    Only the frames asked for are kept, so a long episode costs one frame of memory, not the whole
    episode (LeRobot's decoder keeps every decoded frame and compares every query with every frame).
    The choice is LeRobot's: the nearest frame, the earlier one on a tie, within ``tolerance_s``. A
    file that ends early or does not decode is a ``VideoDecodeError`` naming ``what`` and the file."""
    import av

    if not query:
        return
    from kisa_lerobot.data.ffmpeg_log import ffmpeg_log_level

    fix = "re-encode or restore that file, or leave the episode out with --episodes"
    prev: tuple[float, np.ndarray] | None = None
    q = 0
    try:
        # a damaged file is reported once, below, not by FFmpeg's decoder packet by packet
        with ffmpeg_log_level(av.logging.FATAL), av.open(str(path)) as container:
            stream = container.streams.video[0]
            container.seek(
                round(query[0] / stream.time_base) - 1, backward=True, any_frame=False, stream=stream
            )
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                ts = float(frame.pts * stream.time_base)
                image = None
                while q < len(query) and ts >= query[q]:
                    if prev is not None and abs(prev[0] - query[q]) <= abs(ts - query[q]):
                        chosen_ts, chosen = prev
                    else:
                        if image is None:
                            image = frame.to_ndarray(format="rgb24")
                        chosen_ts, chosen = ts, image
                    if abs(chosen_ts - query[q]) > tolerance_s:
                        raise VideoDecodeError(
                            f"{what}: no frame of {path} near t={query[q]:.4f} s (nearest {chosen_ts:.4f} s); {fix}."
                        )
                    yield chosen
                    q += 1
                if q == len(query):
                    return
                prev = (ts, image if image is not None else frame.to_ndarray(format="rgb24"))
    except (av.error.FFmpegError, OSError) as e:
        raise VideoDecodeError(f"{what}: {path} does not decode ({e}); {fix}.") from None
    while q < len(query):  # past the last decoded frame
        if prev is None or abs(prev[0] - query[q]) > tolerance_s:
            end = "no frame" if prev is None else f"frames up to t={prev[0]:.4f} s"
            raise VideoDecodeError(
                f"{what}: {path} holds {end}, the episode needs t={query[q]:.4f} s (the file is truncated "
                f"or shorter than the episode); {fix}."
            )
        yield prev[1]
        q += 1


def check_episode_videos(dataset, camera_key: str, episodes: list[int]) -> None:
    """``MissingVideoError`` naming every episode of ``episodes`` without a video for the camera(s) of
    ``camera_key`` (several joined with '+'), before anything is decoded."""
    for cam in str(camera_key).split("+"):
        if dataset.meta.features.get(cam, {}).get("dtype") != "video":
            continue
        lacking = []
        for e in episodes:
            try:
                _video_of(dataset, int(e), cam)
            except MissingVideoError:
                lacking.append(int(e))
        if lacking:
            have = [int(e) for e in episodes if int(e) not in set(lacking)]
            raise MissingVideoError(
                f"Episodes {lacking[:20]} of {dataset.repo_id} have no {cam!r} video; annotate the others "
                f"(--episodes='[{','.join(map(str, have))}]') or pass a camera every episode "
                "has (--camera_key)."
            )


def _video_frames(dataset, ep_idx: int, camera_key: str, timestamps: np.ndarray) -> Iterator[np.ndarray]:
    path, from_ts = _video_of(dataset, ep_idx, camera_key)
    query = [from_ts + float(t) for t in timestamps]
    what = f"episode {ep_idx} of {dataset.repo_id}, camera {camera_key!r}"
    return iter_video_frames(path, query, dataset.tolerance_s, what)


def _decode_video_episode(dataset, ep_idx: int, camera_key: str, timestamps: np.ndarray) -> np.ndarray:
    """The frames at ``timestamps`` of one episode from its (possibly shared) video file."""
    return np.stack(list(_video_frames(dataset, ep_idx, camera_key, timestamps)))


def episode_timestamps(dataset, ep_idx: int) -> np.ndarray:
    """float32 [T]: the stored timestamps of one episode's frames."""
    ep = dataset.meta.episodes[int(ep_idx)]
    rows = _relative_rows(dataset, int(ep["dataset_from_index"]), int(ep["dataset_to_index"]))
    column = dataset.hf_dataset.select_columns(["timestamp"]).with_format("numpy")
    return np.asarray(column[rows[0] : rows[0] + len(rows)]["timestamp"], dtype=np.float32)


def iter_frame_chunks(
    dataset, ep_idx: int, camera_key: str, frame_indices: np.ndarray, chunk: int
) -> Iterator[np.ndarray]:
    """uint8 [<= chunk, H, W, 3] arrays of one camera's frames ``frame_indices`` (within the episode,
    ascending), in order: what an encoder streams through so memory does not grow with the episode."""
    _check_camera(dataset, camera_key)
    frame_indices = np.asarray(frame_indices, dtype=np.int64)
    if dataset.meta.features[camera_key]["dtype"] == "image":
        for lo in range(0, len(frame_indices), chunk):
            yield frames_at(dataset, ep_idx, camera_key, frame_indices[lo : lo + chunk])
        return
    stamps = episode_timestamps(dataset, ep_idx)[frame_indices]
    buf: list[np.ndarray] = []
    for frame in _video_frames(dataset, ep_idx, camera_key, stamps):
        buf.append(frame)
        if len(buf) == chunk:
            yield np.stack(buf)
            buf = []
    if buf:
        yield np.stack(buf)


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
