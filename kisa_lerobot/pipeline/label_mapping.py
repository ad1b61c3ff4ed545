"""Subtask rows in other words: another tool's subtask texts mapped onto the skill library.

A dataset labelled by LeRobot's ``lerobot-annotate``, a VLM or a person names each subtask in its own
words ("nudge the red block over to the left"), while ``read_annotations`` only reads a row whose text
is a skill's name or instruction. Each text that matches none is embedded with the run's frozen text
encoder and compared by cosine with every string that names a skill (its name with underscores read
as spaces, its text, its instructions). It maps to the skill of the best match when that similarity
is at least ``threshold`` and beats every other skill's best by ``margin``: mirror skills (left /
right, on / off) differ by one word and sit close in a sentence embedding, so a near tie stays
unknown rather than becoming a wrong label. A ``label_map`` file (JSON ``{"text": "skill name"}``)
decides any text it lists. Rows that stay unknown leave their frames unlabelled; training skips such
episodes, and ``kisa-train`` reports every text mapped and every one left unknown.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F

from kisa_lerobot.cli import ConfigError
from kisa_lerobot.data.columns import UNKNOWN_SKILL
from kisa_lerobot.data.skill_library import SkillLibrary

log = logging.getLogger(__name__)


@dataclass
class LabelMappingConfig:
    """How ``kisa-train`` reads subtask rows whose text names no library skill."""

    enabled: bool = True  # False: such a row is an error naming the text (the library must list it)
    threshold: float = 0.6  # least cosine between the row's text and a string naming the skill
    margin: float = 0.02  # least lead of the best skill over the next one (mirror pairs tie)
    label_map: str | None = None  # JSON {"subtask text": "skill name"}: decides the texts it lists


@dataclass
class TextMapping:
    """What each subtask text of the training data was read as."""

    skills: dict[str, int] = field(default_factory=dict)  # text -> skill index or UNKNOWN_SKILL
    rows: Counter = field(default_factory=Counter)  # rows per outcome: "library", "mapped", "unknown"
    texts: list[dict] = field(default_factory=list)  # one entry per text not in the library

    def summary(self) -> dict:
        """JSON-ready counts and per-text decisions (stored in the checkpoint's training info)."""
        return {
            "rows_library": int(self.rows["library"]),
            "rows_mapped": int(self.rows["mapped"]),
            "rows_unknown": int(self.rows["unknown"]),
            "texts": self.texts,
        }


def _skill_strings(library: SkillLibrary) -> tuple[list[str], list[int]]:
    strings, owners = [], []
    for i, aliases in enumerate(library.aliases()):
        for a in dict.fromkeys([*aliases, library.names[i].replace("_", " ")]):
            strings.append(a)
            owners.append(i)
    return strings, owners


def _read_label_map(path: str, library: SkillLibrary) -> dict[str, int]:
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"--labels.label_map={path}: no such file.") from None
    except json.JSONDecodeError as e:
        raise ConfigError(f"--labels.label_map={path} is not valid JSON ({e}).") from None
    if not isinstance(doc, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in doc.items()
    ):
        raise ConfigError(
            f'--labels.label_map={path} must be one JSON object {{"subtask text": "skill name"}}.'
        )
    try:
        return {text: library.index(name) for text, name in doc.items()}
    except KeyError as e:
        raise ConfigError(f"--labels.label_map={path}: {e.args[0]}") from None


def map_subtask_texts(
    counts: Counter[str], library: SkillLibrary, text_encoder, config: LabelMappingConfig
) -> TextMapping:
    """Decide every text of ``counts`` (subtask text -> rows carrying it) against ``library``."""
    out = TextMapping()
    fixed = _read_label_map(config.label_map, library) if config.label_map else {}
    pending = []
    for text, n in counts.items():
        if text in fixed:
            out.skills[text] = fixed[text]
            out.rows["mapped"] += n
            out.texts.append(
                {"text": text, "rows": n, "skill": library.names[fixed[text]], "by": "label_map"}
            )
            continue
        try:
            library.index_of_text(text)
            out.rows["library"] += n
        except KeyError:
            pending.append(text)
    if not pending or not config.enabled:
        return out
    strings, owners = _skill_strings(library)
    with torch.no_grad():
        names = F.normalize(text_encoder.encode_texts(strings).float(), dim=-1)
        queries = F.normalize(text_encoder.encode_texts(pending).float(), dim=-1)
    sims = queries @ names.T  # [texts, strings]
    per_skill = torch.full((len(pending), len(library)), -2.0).scatter_reduce(
        1, torch.tensor(owners).expand(len(pending), -1), sims, reduce="amax"
    )
    top = per_skill.topk(min(2, len(library)), dim=1)
    for k, text in enumerate(pending):
        best, skill = float(top.values[k, 0]), int(top.indices[k, 0])
        lead = best - float(top.values[k, 1]) if len(library) > 1 else float("inf")
        known = best >= config.threshold and lead >= config.margin
        out.skills[text] = skill if known else UNKNOWN_SKILL
        out.rows["mapped" if known else "unknown"] += counts[text]
        out.texts.append(
            {
                "text": text,
                "rows": counts[text],
                "skill": library.names[skill] if known else None,
                "nearest": library.names[skill],
                "similarity": round(best, 4),
                "lead": round(lead, 4),
                "by": "embedding" if known else "unknown",
            }
        )
    for t in out.texts:
        log.info("subtask text %r -> %s (%s)", t["text"], t["skill"], t["by"])
    return out


def describe(summary: dict) -> str:
    """One line for ``kisa-train``'s report: rows read by the library's words, mapped, left unknown."""
    unknown = [t for t in summary["texts"] if t["skill"] is None]
    mapped = [t for t in summary["texts"] if t["skill"] is not None]
    line = (
        f"subtask rows: {summary['rows_library']} in the library's words, {summary['rows_mapped']} mapped "
        f"by meaning ({len(mapped)} texts), {summary['rows_unknown']} unknown ({len(unknown)} texts)"
    )
    if unknown:
        shown = "; ".join(
            f"{t['text']!r} (nearest {t['nearest']}, {t['similarity']:.2f})" for t in unknown[:5]
        )
        line += (
            f": {shown}{' ...' if len(unknown) > 5 else ''}; their episodes were skipped. Name them with "
            "--labels.label_map=FILE (JSON text -> skill) or add them to the library as instructions"
        )
    return line
