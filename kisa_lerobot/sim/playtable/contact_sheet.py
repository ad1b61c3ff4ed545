"""A contact sheet of one demonstration: the frames around each ground-truth keyframe.

It is the quickest way for a person to check that keyframes land where a subtask visibly finishes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OFFSETS = (-6, -3, 0, 3)


def _save(fig, out_png: str | Path, dpi: int) -> Path:
    """Write the figure as a PNG (its folder made when missing) and free it."""
    import matplotlib.pyplot as plt

    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)
    return out_png


def save_contact_sheet(
    dataset_root: str | Path,
    episode: int = 0,
    out_png: str | Path = "contact_sheet.png",
    camera_key: str | None = None,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kisa_lerobot.data import iter_episodes, open_dataset, read_annotations, read_skill_library
    from kisa_lerobot.sim.playtable.dataset_layout import STATIC_KEY

    root = Path(dataset_root)
    ds = open_dataset(root=root)
    ann = read_annotations(ds)[episode]
    library = read_skill_library(root)
    ep = next(iter_episodes(ds, camera_key or STATIC_KEY, episodes=[episode]))
    rows = len(ann.keyframes)
    fig, axes = plt.subplots(rows, len(OFFSETS), figsize=(2.2 * len(OFFSETS), 2.3 * rows), squeeze=False)
    for r, (kf, seg) in enumerate(zip(ann.keyframes.tolist(), ann.segments, strict=True)):
        for c, off in enumerate(OFFSETS):
            t = int(np.clip(kf + off, 0, ep.length - 1))
            ax = axes[r][c]
            ax.imshow(ep.frames[t])
            ax.set_xticks([])
            ax.set_yticks([])
            label = f"t={t}" + (" (keyframe)" if off == 0 else f" ({off:+d})")
            ax.set_title(label, fontsize=8, color="red" if off == 0 else "black")
            if c == 0:
                name = library.names[seg.skill] if seg.skill >= 0 else "unknown"
                ax.set_ylabel(name, fontsize=8)
    fig.suptitle(f"episode {episode}: {ep.task}", fontsize=8, wrap=True)
    fig.tight_layout()
    return _save(fig, out_png, dpi=100)


def save_level_sheet(
    levels: list[str] | None = None,
    out_png: str | Path = "variation_levels.png",
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4),
    embodiment: str = "hand",
    size: int = 128,
) -> Path:
    """One row per variation level, one column per reset seed, each cell the static camera's first
    frame: a column shares its seed, so along it only what each level names changes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kisa_lerobot.sim.playtable.env import PlaytableEnv
    from kisa_lerobot.sim.playtable.initial_states import INITIAL_STATES
    from kisa_lerobot.sim.playtable.variation import LEVELS

    levels = list(levels or LEVELS)
    fig, axes = plt.subplots(
        len(levels), len(seeds), figsize=(1.9 * len(seeds), 2.0 * len(levels)), squeeze=False
    )
    for r, level in enumerate(levels):
        env = PlaytableEnv(static_size=size, gripper_camera=False, variation=level, embodiment=embodiment)
        try:
            for c, seed in enumerate(seeds):
                state = INITIAL_STATES[(37 * seed) % len(INITIAL_STATES)]
                obs, _ = env.reset(seed=seed, options={"initial_state": state})
                ax = axes[r][c]
                ax.imshow(obs["pixels"]["static"])
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(level, fontsize=9)
                if r == 0:
                    ax.set_title(f"seed {seed}", fontsize=8)
        finally:
            env.close()
    fig.suptitle(f"Playtable variation levels, embodiment {embodiment!r} (columns share a seed)", fontsize=9)
    fig.tight_layout()
    return _save(fig, out_png, dpi=90)


def save_dataset_sheet(
    dataset_root: str | Path, out_png: str | Path = "scene_sheet.png", episodes: int = 8
) -> Path:
    """The first and last frame of a generated split's first `episodes` episodes, every camera, with
    the split's variation level and embodiment (meta/playtable_scene.json) in the title: what the
    split's scenes look like, as recorded."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kisa_lerobot.data import iter_episodes, open_dataset
    from kisa_lerobot.sim.playtable.dataset_layout import GRIPPER_KEY, SCENE_META_FILE, STATIC_KEY

    root = Path(dataset_root)
    ds = open_dataset(root=root)
    meta_path = root / SCENE_META_FILE
    meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists() else {}
    keys = [k for k in (STATIC_KEY, GRIPPER_KEY) if k in ds.meta.video_keys]
    chosen = list(range(min(episodes, ds.num_episodes)))
    cols = 2 * len(keys)
    fig, axes = plt.subplots(len(chosen), cols, figsize=(1.8 * cols, 1.9 * len(chosen)), squeeze=False)
    for c, key in enumerate(keys):
        for r, ep in enumerate(iter_episodes(ds, key, episodes=chosen)):
            for k, t in enumerate((0, ep.length - 1)):
                ax = axes[r][2 * c + k]
                ax.imshow(ep.frames[t])
                ax.set_xticks([])
                ax.set_yticks([])
                if r == 0:
                    ax.set_title(f"{key.rsplit('.', 1)[-1]} {'first' if t == 0 else 'last'}", fontsize=8)
                if 2 * c + k == 0:
                    ax.set_ylabel(f"episode {ep.episode_index}", fontsize=8)
    fig.suptitle(
        f"{root.name}: variation {meta.get('variation', '?')!r}, embodiment {meta.get('embodiment', '?')!r}",
        fontsize=9,
    )
    fig.tight_layout()
    return _save(fig, out_png, dpi=90)
