"""Living beside LeRobot's own language tools, on a real dataset that carries their rows.

LeRobot's ``lerobot-annotate`` pipeline (its real executor, modules, validator and parquet writer; only
the VLM server is replaced by LeRobot's own ``StubVlmClient``) runs over a kisa-annotated video
dataset. What it does to rows it did not write, and that our writer keeps every row it did write, is
what the README's "safe order" rests on.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from data_helpers import mixed_annotations

from kisa_lerobot.data.columns import KEYFRAME, SKILL_CONFIDENCE, SKILL_INDEX, SKILLS_META_FILE
from kisa_lerobot.data.dataset_io import open_dataset
from kisa_lerobot.data.ground_truth import read_annotations, read_skills_metadata
from kisa_lerobot.data.writer import write_annotated_dataset

VLM_SUBTASKS = ["reach for the square", "slide the square"]


def _vlm_reply(messages):
    """One JSON reply that answers every prompt of the plan and interjection modules."""
    return {
        "subtasks": [
            {"text": VLM_SUBTASKS[0], "start": 0.0, "end": 0.6},
            {"text": VLM_SUBTASKS[1], "start": 0.6, "end": 100.0},
        ],
        "memory": "the square is in reach",
        "task": "slide the squares",
        "rephrasings": ["move the squares"],
        "text": "on it",
        "interjection": "now slide it",
        "speech": "sliding it",
        "label": VLM_SUBTASKS[0],
        "description": "the arm moves squares",
    }


def _lerobot_annotate(root: Path) -> None:
    """What ``lerobot-annotate --root=ROOT`` runs (scripts/lerobot_annotate.py), in place."""
    from lerobot.annotations.steerable_pipeline.config import AnnotationPipelineConfig
    from lerobot.annotations.steerable_pipeline.executor import Executor
    from lerobot.annotations.steerable_pipeline.frames import make_frame_provider
    from lerobot.annotations.steerable_pipeline.modules import (
        GeneralVqaModule,
        InterjectionsAndSpeechModule,
        PlanSubtasksMemoryModule,
    )
    from lerobot.annotations.steerable_pipeline.validator import StagingValidator
    from lerobot.annotations.steerable_pipeline.vlm_client import StubVlmClient
    from lerobot.annotations.steerable_pipeline.writer import LanguageColumnsWriter

    cfg = AnnotationPipelineConfig(root=root, video_backend="pyav")
    cfg.plan.n_task_rephrasings = 1
    cfg.interjections.interjection_min_t = 0.0
    cfg.interjections.max_interjections_per_episode = 1
    cfg.vqa.enabled = False
    vlm = StubVlmClient(_vlm_reply)
    frames = make_frame_provider(root, video_backend="pyav")
    Executor(
        config=cfg,
        plan=PlanSubtasksMemoryModule(vlm=vlm, config=cfg.plan, frame_provider=frames),
        interjections=InterjectionsAndSpeechModule(
            vlm=vlm, config=cfg.interjections, seed=cfg.seed, frame_provider=frames
        ),
        vqa=GeneralVqaModule(vlm=vlm, config=cfg.vqa, seed=cfg.seed, frame_provider=frames),
        writer=LanguageColumnsWriter(),
        validator=StagingValidator(dataset_camera_keys=tuple(frames.camera_keys) or None),
    ).run(root)


def _language(root: Path) -> dict[int, dict]:
    """Per global index: the frame's language rows as LeRobot reads them (``tool_calls`` are JSON in
    LeRobot's declared schema, which a rewrite through ``dataset_tools`` stores; its own writer stores
    inferred structs: both read back as the same dicts)."""
    hf = open_dataset(root=root).hf_dataset
    names = [c for c in ("language_persistent", "language_events") if c in hf.column_names]
    columns = {c: hf[c] for c in names}
    return {int(i): {c: columns[c][k] for c in names} for k, i in enumerate(hf["index"])}


def _styles(rows, keep=lambda style: True):
    return [(r["style"], r["content"], r["timestamp"]) for r in rows if keep(r["style"])]


def test_lerobot_annotate_then_kisa_keeps_every_foreign_row(synthetic, annotated_root, tmp_path):
    from lerobot.datasets.language_render import active_at

    source, truth, library, _ = synthetic
    ours = {r["content"] for a in truth.values() for r in _rows_of(a, library)}

    # 1. lerobot-annotate AFTER kisa: it rebuilds both language columns from its own staging only
    after = tmp_path / "lerobot_after_kisa"
    shutil.copytree(annotated_root, after)
    _lerobot_annotate(after)
    lang = _language(after)
    subtasks = {
        r["content"] for v in lang.values() for r in v["language_persistent"] if r["style"] == "subtask"
    }
    assert subtasks == set(VLM_SUBTASKS) and not subtasks & ours  # our subtask rows are gone
    styles = {r["style"] for v in lang.values() for r in v["language_persistent"]}
    assert {"plan", "memory", "task_aug", "subtask"} <= styles
    assert any(v["language_events"] for v in lang.values())  # its speech / interjection events
    # it leaves our per-frame columns and meta/skills.json alone, so the annotations still read back
    assert (after / SKILLS_META_FILE).is_file()
    assert read_annotations(open_dataset(root=after)) == truth  # the VLM's rows are not mistaken for ours

    # 2. kisa AFTER lerobot-annotate: every plan / memory / task_aug row and every event is kept,
    # the subtask rows become ours
    la = open_dataset(root=after)
    anns = mixed_annotations(truth)
    out = write_annotated_dataset(la, anns, library, tmp_path / "kisa_after_lerobot")
    new = _language(out)
    assert new.keys() == lang.keys()
    for i, row in lang.items():
        assert new[i]["language_events"] == row["language_events"]
        assert _styles(new[i]["language_persistent"], lambda s: s != "subtask") == _styles(
            row["language_persistent"], lambda s: s != "subtask"
        )
    back = open_dataset(root=out)
    assert read_annotations(back) == anns
    for e, ann in anns.items():
        lo = int(back.meta.episodes[e]["dataset_from_index"])
        rows = new[lo]["language_persistent"]
        for seg in ann.segments:
            t = float(back[lo + seg.start]["timestamp"])
            expected = None if seg.skill == -1 else library.texts[seg.skill]
            assert active_at(t, persistent=rows, style="subtask")["content"] == expected
            assert active_at(t, persistent=rows, style="plan") == active_at(
                t, persistent=lang[lo]["language_persistent"], style="plan"
            )
    assert read_skills_metadata(out)["provenance"]["subtask_rows"] == "annotator"

    # 3. --keep_subtasks: the VLM's subtask rows stay as they were; our labels are in the columns only
    # (segments then come from the keyframe / skill columns alone: each keyframe closes one)
    kept = write_annotated_dataset(la, truth, library, tmp_path / "kept", keep_subtasks=True)
    kept_lang = _language(kept)
    assert all(kept_lang[i]["language_persistent"] == lang[i]["language_persistent"] for i in lang)
    assert read_annotations(open_dataset(root=kept)) == truth
    assert read_skills_metadata(kept)["provenance"]["subtask_rows"] == "source"

    # 4. a partial re-annotation: episodes left out keep their columns and rows as the source has them
    part = write_annotated_dataset(
        open_dataset(root=out), {1: truth[1]}, library, tmp_path / "part", partial=True
    )
    part_back = read_annotations(open_dataset(root=part))
    assert part_back[1] == truth[1] and part_back[0] == anns[0] and part_back[2] == anns[2]
    part_lang = _language(part)
    lo1, hi1 = (int(source.meta.episodes[1][k]) for k in ("dataset_from_index", "dataset_to_index"))
    assert all(part_lang[i] == new[i] for i in new if not lo1 <= i < hi1)
    assert {KEYFRAME, SKILL_INDEX, SKILL_CONFIDENCE} <= set(open_dataset(root=part).meta.features)


def _rows_of(annotation, library):
    return [{"content": library.texts[s.skill]} for s in annotation.segments if s.skill >= 0]
