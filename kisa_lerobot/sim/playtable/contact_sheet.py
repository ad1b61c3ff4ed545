"""A contact sheet of one demonstration: the frames around each ground-truth keyframe.

It is the quickest way for a person to check that keyframes land where a subtask visibly finishes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

OFFSETS = (-6, -3, 0, 3)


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
    from kisa_lerobot.sim.playtable.demos import STATIC_KEY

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
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png
