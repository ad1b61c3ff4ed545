"""Resumable stages: a stage's output folder, its recorded config and a done-marker.

Why: the study chains minutes-to-hours of work (demos, KISA training, annotation, 15+ policy
trainings, evaluation). A stage is complete when its folder holds ``stage_config.json`` and the
``.done`` marker, which is written last; a rerun with the same config skips it, an interrupted
one (no marker) is redone from scratch or resumed by the stage itself. A rerun whose config differs
from the recorded one is refused, so results never silently mix two settings.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from kisa_lerobot.cli import UserError

DONE_MARKER = ".done"
CONFIG_FILE = "stage_config.json"

T = TypeVar("T")


class StageConfigMismatchError(UserError, RuntimeError):
    """A finished stage was produced with a different config than the one requested now."""


def _normalise(config: dict[str, Any]) -> dict[str, Any]:
    """JSON round trip, so tuples / paths compare equal to what was written."""
    return json.loads(json.dumps(config, sort_keys=True, default=str))


@dataclass
class Stage:
    """One unit of resumable work whose outputs live in ``directory``."""

    name: str
    directory: Path
    config: dict[str, Any]

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        self.config = _normalise(self.config)

    @property
    def done_marker(self) -> Path:
        return self.directory / DONE_MARKER

    @property
    def config_path(self) -> Path:
        return self.directory / CONFIG_FILE

    def is_done(self) -> bool:
        """True when the marker exists; raises if the recorded config differs from this one."""
        if not self.done_marker.is_file():
            return False
        recorded = (
            json.loads(self.config_path.read_text(encoding="utf-8")) if self.config_path.is_file() else {}
        )
        if recorded.get("config") != self.config:
            diff = sorted(
                k
                for k in set(self.config) | set(recorded.get("config", {}))
                if self.config.get(k) != recorded.get("config", {}).get(k)
            )
            raise StageConfigMismatchError(
                f"Stage {self.name!r} in {self.directory} was finished with a different config "
                f"(differing keys: {diff}). Use a new --output_dir, or delete {self.directory} to redo "
                "this stage (later stages that used it must then be deleted too)."
            )
        return True

    def record_start(self) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        self.done_marker.unlink(missing_ok=True)
        self._write({"stage": self.name, "config": self.config, "started": time.time()})

    def mark_done(self, result: dict[str, Any] | None = None) -> None:
        doc = json.loads(self.config_path.read_text(encoding="utf-8"))
        doc.update({"finished": time.time(), "result": _normalise(result or {})})
        doc["wall_s"] = doc["finished"] - doc.get("started", doc["finished"])
        self._write(doc)
        self.done_marker.write_text("done\n", encoding="utf-8")

    def recorded_result(self) -> dict[str, Any]:
        return json.loads(self.config_path.read_text(encoding="utf-8")).get("result", {})

    def _write(self, doc: dict[str, Any]) -> None:
        tmp = self.config_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        tmp.replace(self.config_path)


def run_stage(
    stage: Stage, work: Callable[[], dict[str, Any] | None], log: Callable[[str], None] = print
) -> dict:
    """Run ``work`` unless ``stage`` is already done; returns the stage's recorded result.

    ``work`` writes its outputs under ``stage.directory`` and returns a small JSON-able summary
    (paths, metrics) that later stages and the report read back on a resumed run.
    """
    if stage.is_done():
        log(f"[skip] {stage.name}: done ({stage.directory})")
        return stage.recorded_result()
    log(f"[run ] {stage.name} -> {stage.directory}")
    stage.record_start()
    result = work() or {}
    stage.mark_done(result)
    return stage.recorded_result()
