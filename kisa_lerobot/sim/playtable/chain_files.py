"""Lists of evaluation chains as JSON files.

The study saves the chains it evaluates on, and the demo generator reads that same file to keep
every demo off them (``DemoConfig.eval_chains_file``), so the format lives with the chains rather
than with either user.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from kisa_lerobot.sim.playtable.state import SymbolicState

Chain = tuple[SymbolicState, list[str]]


def chains_to_json(chains: Sequence[Chain]) -> list[dict[str, Any]]:
    return [{"initial_state": asdict(s), "tasks": list(t)} for s, t in chains]


def chains_from_json(doc: list[dict[str, Any]]) -> list[Chain]:
    return [(SymbolicState(**c["initial_state"]), list(c["tasks"])) for c in doc]


def save_chains(chains: Sequence[Chain], path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(chains_to_json(chains), indent=1) + "\n", encoding="utf-8")
    return path


def load_chains(path: str | Path) -> list[Chain]:
    return chains_from_json(json.loads(Path(path).read_text(encoding="utf-8")))
