"""kisa-train on a dataset whose subtask rows name the skills in other words (another tool's labels):
paraphrases map to the skill they mean, unrelated or ambiguous texts stay unknown and their episodes
are skipped, a label_map file decides the texts it lists, and the report counts every row."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
from pipeline_helpers import small_train_config

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.data.ground_truth import NoAnnotationsError
from kisa_lerobot.pipeline.label_mapping import LabelMappingConfig
from kisa_lerobot.pipeline.training import prepare_training_data, run_training, summarize

FPS = 10
# the synthetic library's skills ("move the red square to the top left", ...) in other words
PARAPHRASES = {
    "move_red": "slide the red square into the upper left corner",
    "move_green": "take the green square up to the top right corner",
    "move_blue": "bring the blue square down to the lower right",
    "move_yellow": "shift the yellow square to the lower left corner",
}
UNRELATED = "wave at the camera"  # names no skill
AMBIGUOUS = "move the square"  # close to every skill: no clear lead


def _row(content, t):
    return {"role": "assistant", "content": content, "style": "subtask", "timestamp": t, "camera": None}


@pytest.fixture(scope="module")
def paraphrased(labelled, tmp_path_factory):
    """The labelled fixture's source re-labelled only with subtask rows in other words: episode 0's
    second subtask unrelated, episode 1's first ambiguous, every other row a paraphrase."""
    from lerobot.datasets.dataset_tools import add_features
    from lerobot.datasets.language import LANGUAGE_PERSISTENT, language_feature_info

    source, truth, library, _ = labelled
    rows, odd = {}, {}
    for e, gt in truth.items():
        texts = [PARAPHRASES[library.names[s.skill]] for s in gt.segments]
        if e == 0:
            texts[1], odd[UNRELATED] = UNRELATED, library.names[gt.segments[1].skill]
        if e == 1:
            texts[0], odd[AMBIGUOUS] = AMBIGUOUS, library.names[gt.segments[0].skill]
        rows[e] = [
            {**_row(t, s.start / FPS), "tool_calls": None} for t, s in zip(texts, gt.segments, strict=True)
        ]
    root = tmp_path_factory.mktemp("paraphrased")
    add_features(
        source,
        {
            LANGUAGE_PERSISTENT: (
                lambda row, ep, fr: rows[int(ep)],
                language_feature_info()[LANGUAGE_PERSISTENT],
            )
        },
        output_dir=root / "ds",
        repo_id="local/paraphrased",
    )
    library_file = library.save(root / "skills.json")
    return root / "ds", library_file, truth, odd


def _config(paraphrased, tmp_path, **kw):
    ds_root, library_file, _, _ = paraphrased
    cfg = small_train_config(
        ds_root, tmp_path / "ckpt", tmp_path / "cache", steps=10, skill_library=str(library_file)
    )
    return replace(cfg, **kw)


def test_paraphrased_rows_train_and_are_reported(paraphrased, vision, text, tmp_path):
    _, _, truth, _ = paraphrased
    cfg = _config(paraphrased, tmp_path, val_fraction=0.3)
    result = run_training(cfg, vision, text)
    report = result.checkpoint.train["label_mapping"]
    rows = sum(len(a.segments) for a in truth.values())
    assert (report["rows_library"], report["rows_mapped"], report["rows_unknown"]) == (0, rows - 2, 2)
    by_text = {t["text"]: t for t in report["texts"]}
    assert all(
        by_text[p]["skill"] == name and by_text[p]["by"] == "embedding" for name, p in PARAPHRASES.items()
    )
    assert by_text[UNRELATED]["skill"] is None and by_text[UNRELATED]["similarity"] < 0.6
    assert by_text[AMBIGUOUS]["skill"] is None and by_text[AMBIGUOUS]["lead"] < 0.02
    # the two episodes with an unknown row are skipped, every other one trains with its true labels
    used = result.checkpoint.train["train_episodes"] + result.checkpoint.train["val_episodes"]
    assert used == len(truth) - 2
    line = summarize(result).splitlines()[-1]
    assert line.startswith(f"subtask rows: 0 in the library's words, {rows - 2} mapped by meaning (4 texts)")
    assert f"'{UNRELATED}'" in line and "--labels.label_map" in line


def test_mapped_labels_are_the_truth_and_a_label_map_decides_the_rest(paraphrased, vision, text, tmp_path):
    _, _, truth, odd = paraphrased
    label_map = tmp_path / "label_map.json"
    label_map.write_text(json.dumps(odd))
    cfg = _config(paraphrased, tmp_path, labels=LabelMappingConfig(label_map=str(label_map)))
    data = prepare_training_data(cfg, vision, text)
    report = data.info["label_mapping"]
    assert report["rows_unknown"] == 0
    assert {t["text"]: t["by"] for t in report["texts"]}[UNRELATED] == "label_map"
    read = {e.episode_index: e.truth for e in data.train + data.val}
    assert read == truth  # every episode, every segment and skill as the ground truth


def test_without_mapping_a_row_in_other_words_is_an_error(paraphrased, vision, text, tmp_path):
    cfg = _config(paraphrased, tmp_path, labels=LabelMappingConfig(enabled=False))
    with pytest.raises(NoAnnotationsError, match="is not a skill of the library"):
        prepare_training_data(cfg, vision, text)


def test_a_label_map_naming_no_skill_is_refused(paraphrased, vision, text, tmp_path):
    bad = tmp_path / "label_map.json"
    bad.write_text(json.dumps({UNRELATED: "juggle"}))
    cfg = _config(paraphrased, tmp_path, labels=LabelMappingConfig(label_map=str(bad)))
    with pytest.raises(ConfigError, match="Unknown skill 'juggle'"):
        prepare_training_data(cfg, vision, text)
