"""The policies' training data: state-only copies of the Playtable demos, annotated three ways.

Why state-only: the policies read ``observation.state`` / ``observation.environment_state``
(paper's state-based setting), but LeRobot decodes every camera frame of every sample's history
window (``observation_delta_indices`` apply to all ``observation.*`` keys), which would make
CPU training decode-bound. The cameras are needed only to *annotate*, so annotators read the
video dataset and their annotations are written onto the state-only copy (same episodes, same
frames).

Why no ``language_persistent`` rows: the policies read the ``skill_index`` column, while LeRobot
decodes the per-frame list of language rows with every sample, which nearly doubles the cost of
reading a frame (docs/results.md).

Variants (all the same frames and actions; only the skill columns differ):
- ``ground_truth``: the demos' oracle columns (the upper bound, LISA+GT); also what LCBC and
  LISA (vq) train on, since they ignore the columns.
- ``kisa`` / ``weak``: the columns replaced by an annotator's ``EpisodeAnnotation``s.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from kisa_lerobot.data.annotation import EpisodeAnnotation
from kisa_lerobot.pipeline.boundary_offset import shift_boundaries
from kisa_lerobot.study.stages import Stage, run_stage

if TYPE_CHECKING:
    from kisa_lerobot.study.backbones import Encoders
    from kisa_lerobot.study.config import Resolved

COPIED_META_FILES = ("meta/skills.json", "meta/playtable_episodes.json")


def camera_features(meta) -> list[str]:
    return [k for k, ft in meta.features.items() if ft.get("dtype") in ("video", "image")]


def state_only_copy(source_root: str | Path, output_dir: str | Path, repo_id: str) -> Path:
    """A copy of the dataset at ``source_root`` without its camera features and language rows
    (atomic: written beside, then renamed). Our own meta files (skill library, episode summaries)
    are copied too, since LeRobot's dataset_tools do not carry custom meta files."""
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.language import LANGUAGE_PERSISTENT

    from kisa_lerobot.data import open_dataset
    from kisa_lerobot.data.backend_probe import quiet_backend_probe

    source_root, output_dir = Path(source_root), Path(output_dir)
    source = open_dataset(None, root=source_root)
    dropped = camera_features(source.meta)
    if LANGUAGE_PERSISTENT in source.meta.features:
        dropped.append(LANGUAGE_PERSISTENT)
    output_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{output_dir.name}.tmp-", dir=output_dir.parent))
    try:
        staged = tmp / "dataset"
        if dropped:
            with quiet_backend_probe():  # modify_features reopens the copy without a video backend
                modify_features(source, remove_features=dropped, output_dir=staged, repo_id=repo_id)
        else:
            shutil.copytree(source_root, staged)
        for name in COPIED_META_FILES:
            if (source_root / name).is_file():
                shutil.copy2(source_root / name, staged / name)
        if output_dir.exists():
            shutil.rmtree(output_dir)
        os.replace(staged, output_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return output_dir


def write_variant(
    state_root: str | Path,
    annotations: Mapping[int, EpisodeAnnotation],
    library,
    output_dir: str | Path,
    repo_id: str,
    annotator: str,
    parameters: dict | None = None,
) -> Path:
    """The state-only dataset with its skill columns replaced by ``annotations`` (one per episode)."""
    from kisa_lerobot.data import open_dataset, write_annotated_dataset
    from kisa_lerobot.data.writer import default_provenance

    state_root = Path(state_root)
    source = open_dataset(None, root=state_root)
    out = write_annotated_dataset(
        source,
        dict(annotations),
        library,
        Path(output_dir),
        repo_id=repo_id,
        provenance=default_provenance(annotator=annotator, parameters=parameters or {}),
        overwrite=True,
        language_rows=False,
    )
    episodes_meta = state_root / COPIED_META_FILES[1]
    if episodes_meta.is_file():
        shutil.copy2(episodes_meta, Path(out) / COPIED_META_FILES[1])
    return Path(out)


def annotation_quality(pred: dict, truth: dict) -> dict[str, float]:
    """Mean Table-1 figures (``prediction_metrics``, every column it has) of an annotator on the policy
    demos, whose oracle ground truth is known."""
    from kisa_lerobot.metrics import aggregate
    from kisa_lerobot.pipeline.predict import prediction_metrics

    stats = aggregate(prediction_metrics(p, truth[e], with_skills=True) for e, p in pred.items())
    return {k: v["mean"] for k, v in stats.items()}


def _instruction_only(ds, results: dict, annotator) -> dict:
    """The reference without vision: each demo split into the skills its task names by the KISA
    checkpoint's duration prior alone (``align_chain`` with no similarities)."""
    from kisa_lerobot.data.dataset_io import episode_task
    from kisa_lerobot.model.chain_alignment import align_chain, parse_chain
    from kisa_lerobot.pipeline.predict import to_native

    prior, config = annotator.checkpoint.chain_aligner()
    out = {}
    for e, a in results.items():
        order = parse_chain(episode_task(ds, e), annotator.library.aliases())
        seg = align_chain(None, order, a.sampled_indices, prior, config, len(annotator.library))
        out[e] = to_native(seg, a.sampled_indices, a.length).to_annotation(e)
    return out


def stage_policy_data(
    r: Resolved, root: Path, demos: dict[str, Path], kisa_ckpt: Path, enc: Encoders
) -> dict[str, dict]:
    """c. The policy demos without cameras, with oracle / KISA / weak skill columns. ``kisa`` and
    ``weak`` are aligned to each demo's chain instruction when ``align_to_task`` (every preset): the
    instruction names the segments and their order, the annotator places the boundaries;
    ``kisa_lib`` / ``weak_lib`` label from the whole skill library (the paper's setting)."""
    base = root / "policy_data"
    video_root = demos["policy_train"]
    gt_dir = base / "ground_truth"
    gt = run_stage(
        Stage("policy_data/ground_truth", gt_dir, {"source": str(video_root)}),
        lambda: {
            "root": str(state_only_copy(video_root, gt_dir / "data", "local/playtable_policy_gt")),
            "repo_id": "local/playtable_policy_gt",
        },
    )
    out = {"ground_truth": gt}
    cache = root / "embedding_cache"

    def boundary_offset(annotator, variant: str, align: bool) -> dict:
        """``--kisa_boundary_offset`` in frames; when "calibrated", chosen on the labelled validation
        demos, annotated as the policy demos are (same checkpoint, same alignment)."""
        from kisa_lerobot.data import open_dataset, read_annotations
        from kisa_lerobot.pipeline.boundary_offset import calibrate_boundary_offset, sampling_stride

        if r.kisa_boundary_offset != "calibrated":
            return {"offset": int(r.kisa_boundary_offset)}
        val = open_dataset(None, root=demos["labelled_test"])
        found = annotator.annotate_episodes(val, cache_dir=cache, progress=False, align_to_task=align)
        pred = {e: a.to_episode_annotation(e) for e, a in found}
        stride = sampling_stride([a.length for a in pred.values()], r.kisa_num_frames)
        calibration = calibrate_boundary_offset(pred, read_annotations(val), stride)
        print(f"{variant}: boundary offset {calibration.offset:+d} frames (calibrated)")
        return {**calibration.to_dict(), "calibrated_on": str(demos["labelled_test"])}

    def annotate_kisa(variant: str, align: bool) -> dict:
        from kisa_lerobot.data import open_dataset, read_annotations
        from kisa_lerobot.pipeline.annotator import KisaAnnotator

        annotator = KisaAnnotator.from_pretrained(kisa_ckpt, device=r.device, vision_encoder=enc.vision)
        ds = open_dataset(None, root=video_root)
        results = dict(
            annotator.annotate_episodes(ds, cache_dir=cache, progress=r.progress, align_to_task=align)
        )
        pred = {e: a.to_episode_annotation(e) for e, a in results.items()}
        offset = boundary_offset(annotator, variant, align)
        pred = {e: shift_boundaries(a, offset["offset"]) for e, a in pred.items()}
        repo_id = f"local/playtable_policy_{variant}"
        path = write_variant(
            gt["root"], pred, annotator.library, base / variant / "data", repo_id, "kisa", offset
        )
        truth = read_annotations(ds)
        out = {
            "root": str(path),
            "repo_id": repo_id,
            "quality": annotation_quality(pred, truth),
            "boundary_offset": offset,
        }
        if align:
            out["quality_instruction_only"] = annotation_quality(
                _instruction_only(ds, results, annotator), truth
            )
        return out

    def annotate_weak(variant: str, align: bool) -> dict:
        from kisa_lerobot.data import open_dataset, read_annotations, read_skill_library
        from kisa_lerobot.encoders.cache import EmbeddingCache
        from kisa_lerobot.encoders.sampling import FrameSampling
        from kisa_lerobot.pipeline.episodes import load_labelled_episodes
        from kisa_lerobot.study.weak import WeakAnnotator, WeakAnnotatorConfig

        cfg = WeakAnnotatorConfig()
        cfg.ft.steps, cfg.ft.seed = r.weak_ft_steps, r.seed
        sampling = FrameSampling(num_frames=r.kisa_num_frames)
        labelled = open_dataset(None, root=demos["labelled_train"])
        library = read_skill_library(labelled.root)
        eps = load_labelled_episodes(
            labelled,
            read_annotations(labelled),
            enc.vision,
            r.kisa_camera_key,
            sampling,
            EmbeddingCache(cache),
            progress=r.progress,
        )
        weak = WeakAnnotator.fit(eps, enc.text.encode_texts(list(library.texts)), library, cfg, r.progress)
        chain = {}
        if align:
            val = open_dataset(None, root=demos["labelled_test"])
            val_eps = load_labelled_episodes(
                val, read_annotations(val), enc.vision, r.kisa_camera_key, sampling, EmbeddingCache(cache)
            )
            chain = weak.fit_chain_alignment(eps, val_eps)
        ds = open_dataset(None, root=video_root)
        pred = weak.annotate_dataset(ds, enc.vision, r.kisa_camera_key, sampling, cache, r.progress, align)
        repo_id = f"local/playtable_policy_{variant}"
        path = write_variant(
            gt["root"],
            pred,
            library,
            base / variant / "data",
            repo_id,
            "weak:ft-aligned" if align else "weak:uvd+ft-",
            {**cfg.to_dict(), "chain_alignment": chain},
        )
        return {
            "root": str(path),
            "repo_id": repo_id,
            "quality": annotation_quality(pred, read_annotations(ds)),
        }

    needed = needed_variants(r.methods)
    weak_conf = {
        "source": str(video_root),
        "labelled": str(demos["labelled_train"]),
        "ft_steps": r.weak_ft_steps,
        "num_frames": r.kisa_num_frames,
        "image_size": r.kisa_image_size,
        "seed": r.seed,
    }
    for variant, align in variant_alignment(r.align_to_task).items():
        if variant not in needed:
            continue
        if variant.startswith("kisa"):
            conf = {"source": str(video_root), "checkpoint": str(kisa_ckpt), "align_to_task": align}
            if r.kisa_boundary_offset != "0":  # absent at the default: earlier outputs stay valid
                conf["boundary_offset"] = r.kisa_boundary_offset
            work = annotate_kisa
        else:
            conf, work = {**weak_conf, "align_to_task": align}, annotate_weak
        out[variant] = run_stage(
            Stage(f"policy_data/{variant}", base / variant, conf),
            lambda work=work, variant=variant, align=align: work(variant, align),
        )
    return out


def variant_alignment(align_to_task: bool) -> dict[str, bool]:
    """Annotated variant -> whether its annotator is aligned to each demo's instruction: ``kisa`` and
    ``weak`` follow ``--align_to_task``, the ``_lib`` ones always label from the whole library."""
    return {"kisa": align_to_task, "weak": align_to_task, "kisa_lib": False, "weak_lib": False}


def needed_variants(methods: list[str]) -> set[str]:
    """The policy-data variants the given methods train on."""
    from kisa_lerobot.study.policy_training import METHODS

    return {METHODS[m][2] for m in methods}
