"""The package's shape, read from its source: commands in one folder, no import circles, no upward
imports. Every ``import`` counts, those inside functions too (a lazy import still ties two modules)."""

from __future__ import annotations

import ast
import functools
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "kisa_lerobot"

# Lower layers never import higher ones; a package may import its own modules and any lower layer.
LAYERS = {
    "cli": 0,
    "lerobot_compat": 0,
    "metrics": 0,
    "sharding": 1,
    "data": 2,
    "encoders": 3,
    "sim": 3,
    "model": 4,
    "baselines": 5,
    "policy_common": 5,
    "pipeline": 6,
    "reporting": 7,
    "study": 8,
    "commands": 9,
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(REPO).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The kisa_lerobot modules ``name`` imports, each with the packages Python imports on the way."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
        for target in targets:
            parts = target.split(".")
            for i in range(1, len(parts) + 1):
                prefix = ".".join(parts[:i])
                if prefix in modules and prefix != "kisa_lerobot":
                    found.add(prefix)
    found.discard(name)
    return found


@functools.cache
def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, modules) for name, path in modules.items()}


def _layer(module: str) -> str:
    return module.split(".")[1]


def test_every_package_has_a_layer():
    assert {_layer(m) for m in _graph() if m != "kisa_lerobot"} == set(LAYERS)


def test_no_module_imports_a_higher_layer():
    upward = sorted(
        f"{a} -> {b}"
        for a, deps in _graph().items()
        if a != "kisa_lerobot"
        for b in deps
        if _layer(b) != _layer(a) and LAYERS[_layer(b)] >= LAYERS[_layer(a)]
    )
    assert upward == []


def test_no_import_circles():
    graph = _graph()
    # a package's __init__ importing its own modules is not a circle through them
    edges = {a: {b for b in deps if not a.startswith(b + ".")} for a, deps in graph.items()}
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    circles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                circles.append(path[path.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for start in sorted(edges):
        if start not in state:
            visit(start, [start])
    assert circles == []


def test_console_scripts_live_in_commands():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["scripts"]
    modules = _modules()
    for name, target in scripts.items():
        module, func = target.split(":")
        assert module.startswith("kisa_lerobot.commands.") and module in modules, name
        assert f"def {func}(" in modules[module].read_text(encoding="utf-8"), name


def test_only_commands_run_as_main():
    # the warm training server is started by the study (python -m), not by a user
    runners = sorted(
        name
        for name, path in _modules().items()
        if 'if __name__ == "__main__":' in path.read_text(encoding="utf-8") and _layer(name) != "commands"
    )
    assert runners == ["kisa_lerobot.study.warm_train"]
