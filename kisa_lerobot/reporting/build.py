"""The ``kisa-report`` page of an annotated LeRobot dataset: what it gathers and where it writes it.

    kisa-report --root=outputs/annotated --output=outputs/annotated_report.html \\
        [--ground_truth_root=outputs/playtable/test] [--episodes='[0,1,2]']

Reviewing annotations is what a person does before trusting them, so the page opens with the
segments to check first (unknown skill, or mean confidence below ``--confidence_threshold``), then
a summary (skills used, segment lengths, the confidence distribution, strict and paper-compatible
keyframe metrics when there is a ground truth) and one section per episode: the frames at its
keyframes with their skill, the confidence curve with the keyframes, and the skill timeline
(prediction over ground truth). No server, no network: images and plots are inlined.

Any annotated dataset works: ours (the keyframe / skill columns and ``meta/skills.json``) or one
labelled with ``language_persistent`` subtask rows only (another tool's, e.g. ``lerobot-annotate``:
its distinct subtask texts then form the skill list, unless ``--skill_library`` is given). The ground
truth is ``--ground_truth_root`` (a dataset with the same episodes, e.g. the labelled source), else
the source's subtask rows kept beside ours by ``kisa-annotate --keep_subtasks=true``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from kisa_lerobot.cli import ConfigError, OutputExistsError


@dataclass
class ReportConfig:
    # the annotated dataset: its hub repo id and / or its local folder (as kisa-annotate's --new_*)
    repo_id: str | None = None
    root: str | None = None
    output: str | None = None  # the HTML file (default: <dataset folder>_report.html beside it)
    # a dataset with the same episodes whose annotations are the truth (e.g. the labelled source)
    ground_truth_root: str | None = None
    skill_library: str | None = None  # JSON library, for datasets without meta/skills.json
    camera_key: str | None = None  # the filmstrip's camera (default: the dataset's first)
    episodes: list[int] | None = None  # default: every episode
    # segments with a lower mean confidence are listed first (default: the least confident tenth)
    confidence_threshold: float | None = None
    thumbnail_height: int = 96
    overwrite: bool = False


def output_path(cfg: ReportConfig, dataset_root: Path) -> Path:
    if cfg.output is not None:
        return Path(cfg.output)
    root = Path(dataset_root)
    return root.parent / f"{root.name}_report.html"


def _library(cfg: ReportConfig, ds):
    from kisa_lerobot.data import SKILLS_META_FILE, Skill, SkillLibrary, read_skill_library
    from kisa_lerobot.data.ground_truth import subtask_texts

    if cfg.skill_library:
        return SkillLibrary.load(cfg.skill_library), f"the skill library {cfg.skill_library}"
    if (Path(ds.root) / SKILLS_META_FILE).is_file():
        return read_skill_library(ds.root), SKILLS_META_FILE
    texts = subtask_texts(ds)
    if not texts:
        from kisa_lerobot.data import NoAnnotationsError

        raise NoAnnotationsError(
            f"{ds.root} carries no annotations (no {SKILLS_META_FILE}, no subtask rows); annotate it first "
            "with kisa-annotate."
        )
    return SkillLibrary(tuple(Skill(t) for t in texts)), "the dataset's subtask texts (no library given)"


def _truth(cfg: ReportConfig, ds, library, predicted) -> tuple[dict | None, str]:
    """(ground truth by episode or None, where it came from / why there is none)."""
    from kisa_lerobot.data import NoAnnotationsError, open_dataset, read_annotations, read_skills_metadata

    if cfg.ground_truth_root:
        gt_ds = open_dataset(root=cfg.ground_truth_root)
        try:
            gt_library = _library(ReportConfig(root=cfg.ground_truth_root), gt_ds)[0]
        except NoAnnotationsError:
            gt_library = library
        if gt_library.names != library.names:
            raise ConfigError(
                f"The ground truth at {cfg.ground_truth_root} uses the skills {list(gt_library.names)}, the "
                f"report's dataset {list(library.names)}; compare datasets annotated with one library."
            )
        truth = read_annotations(gt_ds, library)
        for e, ann in predicted.items():
            if e not in truth or truth[e].length != ann.length:
                raise ConfigError(
                    f"Episode {e} of {ds.root} has no counterpart of the same length in the ground truth "
                    f"{cfg.ground_truth_root}; pass the dataset it was annotated from."
                )
        return truth, f"ground truth: {cfg.ground_truth_root}"
    try:
        kept = read_skills_metadata(ds.root).get("provenance", {}).get("subtask_rows") == "source"
    except FileNotFoundError:
        kept = False
    if not kept:
        return None, "no ground truth (pass --ground_truth_root to compare)"
    try:
        return read_annotations(ds, library, from_rows=True), "ground truth: the source's subtask rows"
    except NoAnnotationsError as e:
        return None, f"the source's subtask rows are not library skills, so no comparison ({e})"


def run(cfg: ReportConfig) -> Path:
    if cfg.root is None and cfg.repo_id is None:
        raise ConfigError("No dataset: pass --root=<annotated dataset folder> or --repo_id=<user>/<name>.")
    if cfg.thumbnail_height < 8:
        raise ConfigError(f"--thumbnail_height={cfg.thumbnail_height} is too small; use 8 or more pixels.")
    if cfg.output is not None or cfg.root is not None:
        out = output_path(cfg, Path(cfg.root or "."))
        if out.exists() and not cfg.overwrite:
            raise OutputExistsError(
                f"{out} already exists; choose another --output or pass --overwrite=true."
            )
    from tqdm import tqdm

    from kisa_lerobot.data import camera_keys, open_dataset, read_annotations
    from kisa_lerobot.data.dataset_io import frames_at
    from kisa_lerobot.metrics import aggregate, episode_metrics, mirror_partners
    from kisa_lerobot.reporting import collect, figures
    from kisa_lerobot.reporting.page import Page, render

    ds = open_dataset(cfg.repo_id, root=cfg.root)
    out = output_path(cfg, Path(ds.root))
    if out.exists() and not cfg.overwrite:
        raise OutputExistsError(f"{out} already exists; choose another --output or pass --overwrite=true.")
    library, library_source = _library(cfg, ds)
    predicted = read_annotations(ds, library)
    if cfg.episodes is not None:
        missing = sorted(set(cfg.episodes) - set(predicted))
        if missing:
            raise ConfigError(
                f"Episodes {missing[:20]} are not in {ds.repo_id} (episodes 0..{ds.meta.total_episodes - 1})."
            )
        predicted = {e: predicted[e] for e in sorted(set(cfg.episodes))}
    truth, truth_source = _truth(cfg, ds, library, predicted)
    cams = camera_keys(ds)
    camera = cfg.camera_key or (cams[0] if cams else None)
    if cfg.confidence_threshold is not None:
        threshold = float(cfg.confidence_threshold)
        rule = f"threshold given: --confidence_threshold={threshold}"
    else:
        threshold = collect.default_threshold(predicted)
        rule = "threshold: the 10th percentile of the segments' mean confidence (--confidence_threshold to set it)"
    names, colors = list(library.names), figures.skill_colors(len(library))
    mirrors = mirror_partners(names)

    episodes, plots, thumbs = [], {}, {}
    for e, ann in tqdm(predicted.items(), desc="kisa-report", unit="ep"):
        gt = truth.get(e) if truth else None
        task = " | ".join(str(t) for t in ds.meta.episodes[e]["tasks"])
        view = collect.EpisodeView(e, task, ann, gt, collect.segment_rows(e, ann, library, threshold))
        if gt is not None and len(gt.keyframes):  # the number error needs a true keyframe
            view.metrics = episode_metrics(
                ann.keyframes, gt.keyframes, ann.length, ann.skill_index, gt.skill_index, mirror_of=mirrors
            )
        if camera is not None and len(ann.keyframes):
            frames = frames_at(ds, e, camera, ann.keyframes)
            thumbs[e] = [
                (int(k), figures.thumbnail(f, cfg.thumbnail_height))
                for k, f in zip(ann.keyframes, frames, strict=True)
            ]
        plots[e] = figures.episode_plot(ann, gt, colors, names, threshold)
        episodes.append(view)

    segments = [s for ep in episodes for s in ep.segments]
    frame_conf = [float(c) for ep in episodes for c in ep.annotation.confidence]
    metric_rows = [ep.metrics for ep in episodes if ep.metrics]
    from kisa_lerobot.pipeline.evaluation import METRICS

    page = Page(
        title=f"KISA annotation report: {ds.repo_id}",
        facts=[
            ("dataset", f"{ds.repo_id} at {ds.root}"),
            (
                "episodes",
                f"{len(episodes)} of {ds.meta.total_episodes}, {sum(a.length for a in predicted.values())} frames, {ds.meta.fps} fps",
            ),
            ("skills", f"{len(library)} from {library_source}"),
            ("annotated by", _provenance(ds)),
            ("camera", camera or "none (no filmstrip)"),
            ("comparison", truth_source),
        ],
        names=names,
        colors=colors,
        threshold=threshold,
        threshold_rule=rule,
        usage=collect.skill_usage(episodes, library),
        review=collect.to_review(episodes),
        plots=[
            ("segment lengths", figures.histogram([s.length for s in segments], "segment length (frames)")),
            ("confidence", figures.histogram(frame_conf, "per-frame confidence", threshold=threshold)),
        ],
        metric_columns=list(METRICS),
        metrics=aggregate(metric_rows) if metric_rows else None,
        episodes=episodes,
        episode_plots=plots,
        thumbnails=thumbs,
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", dir=out.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(render(page))
        os.replace(tmp, out)  # a reader never sees half a page
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def _provenance(ds) -> str:
    from kisa_lerobot.data import read_skills_metadata

    try:
        prov = read_skills_metadata(ds.root).get("provenance", {})
    except FileNotFoundError:
        return "another tool (no meta/skills.json)"
    parts = [str(prov.get("annotator", "unspecified")), f"kisa-lerobot {prov.get('annotator_version', '?')}"]
    if prov.get("checkpoint_sha256"):
        parts.append(f"checkpoint {str(prov['checkpoint_sha256'])[:12]}")
    return ", ".join(parts)
