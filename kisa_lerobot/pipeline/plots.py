"""The paper's two diagnostic figures, as PNG files (matplotlib, Agg backend).

- ``plot_confidence`` (paper Fig. 1): the confidence curve ``f_i = max_s cos(v_i, psi(l_s))`` over
  native frames, predicted keyframes as solid red lines, ground-truth keyframes as dashed black lines,
  and the predicted / true skill of each segment written along the top.
- ``plot_similarity`` (paper Fig. 7): the skill-by-frame cosine-similarity heatmap on the sampled
  timeline, with the ground-truth segment boundaries and, per segment, the true skill outlined.
- ``plot_confusion``: frames of each true skill by predicted skill, each row normalised, mirror
  partners (left / right, on / off, ...) outlined.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _short(name: str, width: int = 22) -> str:
    return name if len(name) <= width else name[: width - 1] + "…"


def plot_confidence(
    path: str | Path,
    confidence: np.ndarray,
    pred_keyframes: np.ndarray,
    gt_keyframes: np.ndarray | None = None,
    pred_segment_skills: np.ndarray | None = None,
    gt_segments=None,
    skill_names: tuple[str, ...] = (),
    title: str = "",
) -> Path:
    """Save the confidence-curve figure to ``path`` (PNG) and return it."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    conf = np.asarray(confidence, dtype=np.float64)
    t = np.arange(len(conf))
    fig, ax = plt.subplots(figsize=(11, 4.2), dpi=110)
    ax.plot(t, conf, color="tab:blue", lw=1.8, label="confidence $f_i$ = max$_s$ cos($v_i$, $\\psi(l_s)$)")
    for j, k in enumerate(np.asarray(pred_keyframes)):
        ax.axvline(k, color="tab:red", lw=1.6, alpha=0.85, label="predicted keyframe" if j == 0 else None)
    if gt_keyframes is not None:
        for j, k in enumerate(np.asarray(gt_keyframes)):
            ax.axvline(k, color="black", ls="--", lw=1.2, label="ground-truth keyframe" if j == 0 else None)
    lo, hi = float(np.min(conf)), float(np.max(conf))
    pad = max(0.05, 0.1 * (hi - lo))
    ax.set_ylim(lo - pad, hi + 4.0 * pad)
    rows = (hi + 3.4 * pad, hi + 2.8 * pad, hi + 1.9 * pad)  # predicted (two staggered rows), truth
    span = max(1, len(conf) - 1)

    def label(s: int, e: int, sk: int) -> str:
        # as many characters as the segment is wide (about 150 fit across the axis), so labels never collide
        return _short(skill_names[sk] if sk >= 0 else "unknown", max(2, int(150 * (e - s + 1) / (span + 1))))

    if pred_segment_skills is not None and skill_names:
        starts = np.concatenate([[0], np.asarray(pred_keyframes)[:-1] + 1])
        for j, (s, e, sk) in enumerate(zip(starts, pred_keyframes, pred_segment_skills, strict=True)):
            ax.text(
                (s + e) / 2,
                rows[j % 2],
                label(int(s), int(e), int(sk)),
                ha="center",
                va="center",
                fontsize=7,
                color="tab:red",
            )
    if gt_segments is not None and skill_names:
        for seg in gt_segments:
            ax.text(
                (seg.start + seg.end) / 2,
                rows[2],
                label(seg.start, seg.end, seg.skill),
                ha="center",
                va="center",
                fontsize=7,
                color="black",
            )
    if skill_names and (pred_segment_skills is not None or gt_segments is not None):
        trans = ax.get_yaxis_transform()
        ax.text(
            -0.01,
            (rows[0] + rows[1]) / 2,
            "predicted",
            transform=trans,
            ha="right",
            va="center",
            fontsize=7.5,
            color="tab:red",
        )
        ax.text(-0.01, rows[2], "truth", transform=trans, ha="right", va="center", fontsize=7.5)
        ax.axhline(hi + 1.4 * pad, color="0.7", lw=0.8)
        ax.set_yticks([t for t in ax.get_yticks() if lo - pad <= t <= hi + pad])
    ax.set_xlabel("frame")
    ax.set_ylabel("confidence (cosine)")
    ax.set_xlim(0, max(1, len(conf) - 1))
    ax.set_title(title or "KISA confidence curve", fontsize=10)
    ax.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax.grid(alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_similarity(
    path: str | Path,
    similarity: np.ndarray,
    skill_names: tuple[str, ...],
    sampled_indices: np.ndarray | None = None,
    gt_sampled_segments=None,
    pred_sampled_keyframes: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """Save the skill-by-frame heatmap of ``similarity`` [T', S] to ``path`` (PNG) and return it.
    ``gt_sampled_segments``: (start, end, skill) on the sampled timeline, outlined in white."""
    plt = _pyplot()
    from matplotlib.patches import Rectangle

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    sim = np.asarray(similarity, dtype=np.float64).T  # [S, T']
    n_skills, n_frames = sim.shape
    fig_h = max(3.0, 0.28 * n_skills + 1.6)
    fig, ax = plt.subplots(figsize=(11, fig_h), dpi=110)
    im = ax.imshow(sim, aspect="auto", cmap="viridis", interpolation="nearest", origin="upper")
    ax.set_yticks(np.arange(n_skills))
    ax.set_yticklabels([_short(n, 28) for n in skill_names], fontsize=7.5)
    if gt_sampled_segments is not None:
        for s, e, k in gt_sampled_segments:
            if k >= 0:
                ax.add_patch(Rectangle((s - 0.5, k - 0.5), e - s + 1, 1, fill=False, ec="white", lw=1.6))
            ax.axvline(e + 0.5, color="white", ls="--", lw=0.8, alpha=0.7)
    if pred_sampled_keyframes is not None:
        for k in np.asarray(pred_sampled_keyframes):
            ax.plot([k], [-0.5], marker="v", color="tab:red", ms=7, clip_on=False)
    if sampled_indices is not None and len(sampled_indices) == n_frames:
        ticks = np.linspace(0, n_frames - 1, min(n_frames, 9)).round().astype(int)
        ax.set_xticks(ticks)
        ax.set_xticklabels([str(int(sampled_indices[t])) for t in ticks])
        ax.set_xlabel("frame (native index of the sampled frame)")
    else:
        ax.set_xlabel("sampled frame")
    cb = fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01)
    cb.set_label("cos($v_i$, $\\psi(l_s)$)", fontsize=8)
    ax.set_title(
        title or "skill-by-frame similarity (white boxes: ground truth; red marks: predicted keyframes)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_confusion(path: str | Path, counts: np.ndarray, skill_names, title: str = "") -> Path:
    """Save the row-normalised confusion matrix ``counts`` [S, S + 1] (last column: unknown) to ``path``
    (PNG); cells of at least 5 % carry their percentage, mirror-partner cells are outlined."""
    from kisa_lerobot.metrics import mirror_partners

    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    counts = np.asarray(counts, dtype=np.float64)
    rows = counts.sum(axis=1, keepdims=True)
    frac = np.divide(counts, rows, out=np.zeros_like(counts), where=rows > 0)
    n = len(skill_names)
    fig, ax = plt.subplots(figsize=(0.45 * n + 4, 0.4 * n + 2.5), dpi=110)
    im = ax.imshow(frac, cmap="Blues", vmin=0.0, vmax=1.0, aspect="auto")
    for r, c in np.argwhere(frac >= 0.05):
        ax.text(
            c,
            r,
            f"{100 * frac[r, c]:.0f}",
            ha="center",
            va="center",
            fontsize=7,
            color="white" if frac[r, c] > 0.6 else "black",
        )
    for r, c in enumerate(mirror_partners(skill_names)):
        if c >= 0:
            ax.add_patch(plt.Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False, ec="tab:red", lw=1.2))
    ax.set_xticks(
        range(n + 1), [_short(x) for x in skill_names] + ["unknown"], rotation=60, ha="right", fontsize=8
    )
    ax.set_yticks(
        range(n),
        [f"{_short(x)} ({int(k)})" for x, k in zip(skill_names, rows[:, 0], strict=True)],
        fontsize=8,
    )
    ax.set_xlabel("predicted skill (red outline: the true skill's mirror partner)")
    ax.set_ylabel("true skill (frames)")
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.03, label="fraction of the true skill's frames")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
