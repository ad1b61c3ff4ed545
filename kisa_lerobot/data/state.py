"""The robot's own state as a second input stream: which float features, their statistics, their values.

``state_keys`` names one float feature of a LeRobot dataset (``observation.state``) or several joined
with ``+``; per frame they are concatenated in that order. They are normalised with the training
dataset's statistics (``meta/stats.json``, as LeRobot's own normalisation does), which the checkpoint
stores, so annotating another dataset uses the same scaling.

``observation.environment_state`` is refused by name in Playtable's figures and warned about here:
it is the simulator's object state, which the task oracle reads, so a model fed it is handed the
ground truth it is scored against.
"""

from __future__ import annotations

import logging

import numpy as np

log = logging.getLogger(__name__)

STATE_SEPARATOR = "+"
LEAKY_STATE_KEYS = ("observation.environment_state",)
FLOAT_DTYPES = ("float32", "float64", "float16")


class StateKeyError(KeyError):
    """A state key is missing from a dataset or is not a 1-D float feature; the message says the fix."""

    def __str__(self) -> str:  # KeyError quotes its argument; show the message as written
        return str(self.args[0]) if self.args else ""


def split_state_keys(state_keys: str | None) -> list[str]:
    """The features named by ``state_keys`` (None or "" = none)."""
    if not state_keys:
        return []
    keys = [k.strip() for k in str(state_keys).split(STATE_SEPARATOR)]
    if any(not k for k in keys) or len(set(keys)) != len(keys):
        raise ValueError(
            f"state_keys {state_keys!r} names an empty or repeated feature; give one float feature key or "
            f"several joined with '{STATE_SEPARATOR}', e.g. observation.state."
        )
    return keys


def float_features(dataset) -> dict[str, int]:
    """The dataset's 1-D float features and their sizes (the candidates for ``state_keys``)."""
    out = {}
    for key, spec in dataset.meta.features.items():
        shape = tuple(spec.get("shape") or ())
        if spec.get("dtype") in FLOAT_DTYPES and len(shape) == 1:
            out[key] = int(shape[0])
    return out


def check_state_keys(dataset, state_keys: str | None, what: str = "state_keys") -> list[int]:
    """Sizes of the named features; a clear ``StateKeyError`` when the dataset lacks one."""
    keys = split_state_keys(state_keys)
    available = float_features(dataset)
    missing = [k for k in keys if k not in available]
    if missing:
        raise StateKeyError(
            f"Dataset {dataset.repo_id} has no float feature {missing} ({what}={state_keys!r}); its 1-D float "
            f"features are {sorted(available)}. Train on features this dataset has (--state_keys=a+b), "
            "or vision only (--state_keys=null), or use a checkpoint trained that way."
        )
    for k in keys:
        if k in LEAKY_STATE_KEYS:
            log.warning(
                "state key %s is the simulator's object state; on Playtable the task oracle reads it, so "
                "figures with it are not comparable to vision (+ robot state) ones.",
                k,
            )
    return [available[k] for k in keys]


def state_statistics(dataset, state_keys: str | None) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and std (float32 [D]) of the named features from the dataset's stats."""
    keys = split_state_keys(state_keys)
    check_state_keys(dataset, state_keys)
    means, stds = [], []
    for k in keys:
        stats = (dataset.meta.stats or {}).get(k)
        if stats is None or "mean" not in stats or "std" not in stats:
            raise StateKeyError(
                f"Dataset {dataset.repo_id} has no mean / std for {k} in meta/stats.json; recompute its stats "
                "(lerobot.datasets.compute_stats) before training on it."
            )
        means.append(np.asarray(stats["mean"], dtype=np.float32).reshape(-1))
        stds.append(np.asarray(stats["std"], dtype=np.float32).reshape(-1))
    return np.concatenate(means), np.concatenate(stds)


def episode_states(dataset, state_keys: str | None, episodes: list[int]) -> dict[int, np.ndarray]:
    """Per episode, the named features of every native frame: float32 [T, D] (columns read once)."""
    from kisa_lerobot.data.dataset_io import _relative_rows

    keys = split_state_keys(state_keys)
    check_state_keys(dataset, state_keys)
    table = dataset.hf_dataset.select_columns(["index", *keys]).with_format("numpy")
    out = {}
    for e in episodes:
        ep = dataset.meta.episodes[int(e)]
        start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        rel = _relative_rows(dataset, start, stop)
        rows = (
            table[rel[0] : rel[0] + len(rel)] if rel == list(range(rel[0], rel[0] + len(rel))) else table[rel]
        )
        if not np.array_equal(rows["index"], np.arange(start, stop)):
            raise ValueError(
                f"Episode {e}: rows of {dataset.repo_id} are not in frame order; the dataset is corrupt."
            )
        values = np.concatenate(
            [np.asarray(rows[k], dtype=np.float32).reshape(stop - start, -1) for k in keys], 1
        )
        if not np.isfinite(values).all():
            raise ValueError(f"Episode {e} of {dataset.repo_id}: {state_keys} holds NaN or inf.")
        out[int(e)] = values
    return out
