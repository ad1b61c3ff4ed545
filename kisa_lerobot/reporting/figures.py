"""The report's pictures, encoded for inlining: matplotlib plots as PNG and keyframe thumbnails as
JPEG, both returned as ``data:`` URIs so the page needs no other file and no network."""

from __future__ import annotations

import base64
import io

import numpy as np

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.data.columns import UNKNOWN_SKILL

UNKNOWN_COLOR = "#9e9e9e"


def data_uri(payload: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(payload).decode('ascii')}"


def skill_colors(num_skills: int) -> list[str]:
    """One distinct colour per skill (tab20, then evenly spaced hues beyond 20 skills)."""
    from matplotlib import colormaps
    from matplotlib.colors import to_hex

    cmap = colormaps["tab20"] if num_skills <= 20 else colormaps["hsv"]
    n = max(num_skills, 1)
    return [to_hex(cmap(i if num_skills <= 20 else i / n)) for i in range(num_skills)]


def color_of(colors: list[str], skill: int) -> str:
    return UNKNOWN_COLOR if skill == UNKNOWN_SKILL or skill >= len(colors) else colors[skill]


def thumbnail(frame: np.ndarray, height: int) -> str:
    """A JPEG ``data:`` URI of ``frame`` (uint8 HxWx3) scaled to ``height`` pixels."""
    from PIL import Image

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    width = max(1, round(img.width * height / img.height))
    img = img.resize((width, height), Image.Resampling.LANCZOS)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=85)
    return data_uri(buf.getvalue(), "image/jpeg")


def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    plt.close(fig)
    return data_uri(buf.getvalue(), "image/png")


def _timeline(ax, annotation: EpisodeAnnotation, colors: list[str], names: list[str], label: str) -> None:
    for seg in annotation.segments:
        ax.broken_barh([(seg.start - 0.5, seg.length)], (0, 1), color=color_of(colors, seg.skill))
        if seg.length >= annotation.length * 0.08:  # name the wide bars; the table names all
            name = "unknown" if seg.skill == UNKNOWN_SKILL else names[seg.skill]
            ax.text(
                seg.start - 0.5 + seg.length / 2,
                0.5,
                name,
                ha="center",
                va="center",
                fontsize=7,
                clip_on=True,
            )
    ax.set_ylim(0, 1)
    ax.set_yticks([0.5], [label])
    ax.tick_params(axis="y", length=0)


def episode_plot(
    annotation: EpisodeAnnotation,
    truth: EpisodeAnnotation | None,
    colors: list[str],
    names: list[str],
    threshold: float,
) -> str:
    """Confidence curve with the keyframes and the flagging threshold, over the skill timeline of
    the annotation (and of the ground truth below it, when there is one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = 3 if truth is not None else 2
    fig, axes = plt.subplots(
        rows,
        1,
        figsize=(9.0, 1.6 + 0.45 * rows),
        dpi=80,
        sharex=True,
        gridspec_kw={"height_ratios": [3] + [0.7] * (rows - 1)},
    )
    ax = axes[0]
    frames = np.arange(annotation.length)
    ax.plot(frames, annotation.confidence, color="#1f3b73", lw=1.2, label="confidence")
    ax.axhline(threshold, color="#c0392b", lw=0.8, ls=":", label=f"threshold {threshold:.2f}")
    for k in annotation.keyframes:
        ax.axvline(int(k), color="#333333", lw=0.8, ls="--")
    if truth is not None:
        for k in truth.keyframes:
            ax.axvline(int(k), color="#27ae60", lw=2.0, alpha=0.35)
    ax.set_ylabel("confidence")
    ax.set_xlim(-0.5, annotation.length - 0.5)
    ax.legend(loc="lower right", fontsize=7, frameon=False)
    _timeline(axes[1], annotation, colors, names, "predicted")
    if truth is not None:
        _timeline(axes[2], truth, colors, names, "truth")
    axes[-1].set_xlabel("frame")
    fig.tight_layout(pad=0.4)
    return _png(fig)


def histogram(values, xlabel: str, bins=30, threshold: float | None = None) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.6, 2.6), dpi=80)
    ax.hist(np.asarray(values, dtype=np.float64), bins=bins, color="#1f3b73")
    if threshold is not None:
        ax.axvline(threshold, color="#c0392b", ls=":", label=f"threshold {threshold:.2f}")
        ax.legend(fontsize=7, frameon=False)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    fig.tight_layout(pad=0.4)
    return _png(fig)
