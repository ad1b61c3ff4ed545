"""The suite runs in two pytest-xdist processes (pyproject's ``-n 2 --dist loadgroup``); what one
process must run together is grouped here, so each expensive fixture is built once:

- a test folder is one group: its conftest's session fixtures (trained checkpoints, generated
  demos) and its files' module fixtures stay in one process;
- in ``tests/study`` the tests on the shared ci study (``study_run``) are one group and every other
  file its own, the study group queued first: it is the longest chain of work.
"""

from __future__ import annotations

from pathlib import Path

import pytest

STUDY_GROUP = "study/study_run"


def _group(item: pytest.Item, tests: Path) -> str:
    rel = Path(item.path).relative_to(tests)
    if rel.parts[0] == "study":
        return STUDY_GROUP if "study_run" in item.fixturenames else f"study/{rel.stem}"
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    tests = Path(__file__).parent
    groups = {id(item): _group(item, tests) for item in items}
    items.sort(key=lambda item: groups[id(item)] != STUDY_GROUP)  # stable: the study first
    for item in items:
        item.add_marker(pytest.mark.xdist_group(groups[id(item)]))
