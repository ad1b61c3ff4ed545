"""The skill library: the closed set of skills an annotator may assign to a segment.

A dataset's ``skill_index`` column is an index into this library, so the library travels with the
dataset (``meta/skills.json``) and with every checkpoint (by ``sha256()``): an index is meaningless
without the exact list it points into.

JSON format::

    {"version": 1, "skills": [{"name": "open_drawer", "instructions": ["open the drawer", ...]}, ...]}
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kisa_lerobot.cli import UserError

SKILL_LIBRARY_VERSION = 1


class SkillLibraryError(UserError, ValueError):
    """A skill library is malformed; the message names the problem and how to fix it."""


@dataclass(frozen=True)
class Skill:
    """One skill: a unique ``name`` (identifier) and optional natural-language phrasings."""

    name: str
    instructions: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise SkillLibraryError(
                f"Skill name must be a string, got {type(self.name).__name__} {self.name!r}; "
                "write every skill name as a JSON string."
            )
        if not self.name.strip():
            raise SkillLibraryError("Skill name is empty; give every skill a non-empty name.")
        if isinstance(self.instructions, str) or not isinstance(self.instructions, Iterable):
            raise SkillLibraryError(
                f"Instructions of skill {self.name!r} must be a list of strings, got {self.instructions!r}; "
                'write them as ["phrase one", "phrase two"].'
            )
        instructions = tuple(self.instructions)
        for text in instructions:
            if not isinstance(text, str):
                raise SkillLibraryError(
                    f"Instruction {text!r} of skill {self.name!r} is a {type(text).__name__}, not a string; "
                    "write every instruction as a JSON string."
                )
            if not text.strip():
                raise SkillLibraryError(
                    f"Skill {self.name!r} has an empty instruction; remove it or write the phrase."
                )
        object.__setattr__(self, "instructions", instructions)

    @property
    def text(self) -> str:
        """The text that stands for this skill (embedded by text encoders, written as subtask content):
        the first instruction when there is one (a natural phrase embeds better than an identifier),
        otherwise the name."""
        return self.instructions[0] if self.instructions else self.name

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "instructions": list(self.instructions)}


@dataclass(frozen=True)
class SkillLibrary:
    """An ordered, non-empty list of uniquely named skills. Position = ``skill_index``."""

    skills: tuple[Skill, ...]
    version: int = SKILL_LIBRARY_VERSION
    _by_name: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.version, bool) or self.version != SKILL_LIBRARY_VERSION:
            raise SkillLibraryError(
                f"Skill library version {self.version!r} is not supported; this kisa-lerobot reads "
                f'version {SKILL_LIBRARY_VERSION}. Set "version": {SKILL_LIBRARY_VERSION}.'
            )
        skills = tuple(self.skills)
        if not skills:
            raise SkillLibraryError('The skill library is empty; list at least one skill under "skills".')
        for s in skills:
            if not isinstance(s, Skill):
                raise SkillLibraryError(f"Expected Skill objects, got {type(s).__name__} {s!r}.")
        by_name: dict[str, int] = {}
        for i, s in enumerate(skills):
            if s.name in by_name:
                raise SkillLibraryError(
                    f"Duplicate skill name {s.name!r} (positions {by_name[s.name]} and {i}); "
                    "skill names must be unique — rename or merge them."
                )
            by_name[s.name] = i
        object.__setattr__(self, "skills", skills)
        object.__setattr__(self, "_by_name", by_name)

    @classmethod
    def from_names(cls, names: Iterable[str]) -> SkillLibrary:
        """A library whose skills have names only (their text is the name)."""
        return cls(tuple(Skill(n) for n in names))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.skills)

    @property
    def texts(self) -> tuple[str, ...]:
        """Per skill, the text used for embedding and subtask rows (see ``Skill.text``)."""
        return tuple(s.text for s in self.skills)

    def aliases(self) -> list[list[str]]:
        """Per skill, every string that names it: name, text, then its other instructions."""
        return [list(dict.fromkeys([s.name, s.text, *s.instructions])) for s in self.skills]

    def index(self, name: str) -> int:
        """Position of the skill called ``name``; KeyError naming the known skills otherwise."""
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"Unknown skill {name!r}; the library has {list(self.names)}.") from None

    def index_of_text(self, text: str) -> int:
        """Index of the skill whose name, text or any instruction equals ``text`` (for reading
        subtask rows written by us or by other tools); KeyError if none does."""
        if text in self._by_name:
            return self._by_name[text]
        for i, s in enumerate(self.skills):
            if text in s.instructions:
                return i
        raise KeyError(
            f"No skill of the library has the name or instruction {text!r}; known: {list(self.names)}."
        )

    def __len__(self) -> int:
        return len(self.skills)

    def __getitem__(self, i: int) -> Skill:
        return self.skills[i]

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "skills": [s.to_dict() for s in self.skills]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SkillLibrary:
        if not isinstance(data, Mapping):
            raise SkillLibraryError(
                f'A skill library must be a JSON object with "version" and "skills", got {type(data).__name__}.'
            )
        if "version" not in data:
            raise SkillLibraryError(
                f'The skill library has no "version"; add "version": {SKILL_LIBRARY_VERSION}.'
            )
        raw = data.get("skills")
        if not isinstance(raw, list):
            raise SkillLibraryError(
                f'"skills" must be a list of {{"name": ..., "instructions": [...]}} objects, got {raw!r}.'
            )
        skills = []
        for i, entry in enumerate(raw):
            if isinstance(entry, str):
                raise SkillLibraryError(
                    f'Skill {i} is the bare string {entry!r}; write it as {{"name": {json.dumps(entry)}}}.'
                )
            if not isinstance(entry, Mapping) or "name" not in entry:
                raise SkillLibraryError(f'Skill {i} must be an object with a "name", got {entry!r}.')
            unknown = set(entry) - {"name", "instructions"}
            if unknown:
                raise SkillLibraryError(
                    f'Skill {i} has unknown keys {sorted(unknown)}; only "name" and "instructions" are allowed.'
                )
            skills.append(Skill(entry["name"], entry.get("instructions", ())))
        return cls(tuple(skills), version=data["version"])

    def canonical_json(self) -> str:
        """Deterministic JSON (sorted keys, no whitespace) so equal libraries hash equally."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"), ensure_ascii=False)

    def sha256(self) -> str:
        """Hex digest of ``canonical_json()``: checkpoints record it to refuse a mismatched library."""
        return hashlib.sha256(self.canonical_json().encode("utf-8")).hexdigest()

    @classmethod
    def load(cls, path: str | Path) -> SkillLibrary:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Skill library file {path} does not exist; check the path.")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise SkillLibraryError(
                f"{path} is not valid JSON ({e}); fix the syntax at that position."
            ) from e
        try:
            return cls.from_dict(data)
        except SkillLibraryError as e:
            raise SkillLibraryError(f"{path}: {e}") from e

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
        return path
