"""On-disk cache of frame embeddings, so training epochs and repeated annotation never re-run
the vision encoder.

One safetensors file per (dataset fingerprint, episode, camera, encoder, frame sampling). The
key is also written into the file's metadata and checked on read, so a file that was moved or a
hash collision in the path can never be served for the wrong key. Writes go to a temporary file
in the same folder followed by `os.replace`, so an interrupted run leaves either the old file or
none, never half of one.

The dataset fingerprint hashes the repo id, `meta/info.json` and the episodes / tasks metadata
(lengths, per-episode stats of every feature, video offsets): a different dataset, or the same
repo id with different content, never hits the cache.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def _slug(text: str) -> str:
    """Filesystem-safe, readable rendering of a key part, with a hash suffix to keep it unique."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:8]
    return f"{_SAFE.sub('_', text)[:60]}-{digest}"


def dataset_fingerprint(dataset) -> str:
    """Content hash of a LeRobot dataset's metadata (repo id + info.json + episodes + tasks).

    Works from the files under `dataset.meta.root/meta`, so it costs a few file reads and never
    touches the videos.
    """
    meta = dataset.meta
    root = Path(meta.root)
    info = root / "meta" / "info.json"
    if not info.is_file():
        raise FileNotFoundError(f"{info} missing: cannot fingerprint a dataset without meta/info.json")
    h = hashlib.sha256()
    h.update(str(meta.repo_id).encode())
    files = [info]
    files += sorted((root / "meta" / "episodes").rglob("*.parquet"))
    files += sorted((root / "meta").glob("tasks*"))
    if len(files) == 1:
        raise FileNotFoundError(
            f"{root / 'meta' / 'episodes'} has no parquet files: is {root} a finalized LeRobot v3 dataset?"
        )
    for f in files:
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class CacheKey:
    """Everything that determines an episode's frame embeddings."""

    dataset_fingerprint: str
    episode_index: int
    camera_key: str
    encoder_name: str
    sampling_id: str

    def as_metadata(self) -> dict[str, str]:
        return {k: str(v) for k, v in asdict(self).items()}


class EmbeddingCache:
    """Frame-embedding store under `root`; see the module docstring for the guarantees."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, key: CacheKey) -> Path:
        return (
            self.root
            / key.dataset_fingerprint
            / _slug(key.encoder_name)
            / _slug(key.camera_key)
            / _slug(key.sampling_id)
            / f"episode_{int(key.episode_index):06d}.safetensors"
        )

    def load(self, key: CacheKey) -> dict[str, torch.Tensor] | None:
        """The cached tensors for `key`, or None when absent."""
        path = self.path(key)
        if not path.is_file():
            return None
        with safe_open(str(path), framework="pt", device="cpu") as f:
            stored = f.metadata() or {}
            if stored != key.as_metadata():
                raise ValueError(
                    f"cache file {path} was written for key {stored}, not {key.as_metadata()}; "
                    f"delete {self.root} or use another cache folder."
                )
            return {name: f.get_tensor(name) for name in f.keys()}

    def save(self, key: CacheKey, tensors: dict[str, torch.Tensor]) -> Path:
        """Atomically write `tensors` for `key` (temp file in the same folder + os.replace)."""
        path = self.path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".safetensors")
        os.close(fd)
        try:
            save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, tmp, key.as_metadata())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    def get_or_compute(
        self, key: CacheKey, compute_fn: Callable[[], dict[str, torch.Tensor] | torch.Tensor]
    ) -> dict[str, torch.Tensor]:
        """Cached tensors for `key`; on a miss run `compute_fn` once, store and return its result.

        `compute_fn` returns a dict of tensors or a single tensor (stored as "embeddings").
        """
        hit = self.load(key)
        if hit is not None:
            return hit
        out = compute_fn()
        tensors = {"embeddings": out} if isinstance(out, torch.Tensor) else dict(out)
        self.save(key, tensors)
        return tensors
