"""The package's layers: no module imports from a layer above its own.

Every ``import`` and ``from … import`` of every module under ``workbench/`` is read with ``ast``:
module level, inside functions (lazy imports) and under ``if TYPE_CHECKING:`` alike.  A module's
layer is that of its subpackage (or top-level module); imports within one layer are free.

    base        errors, io, provenance, resources, document (the document model and its renderers)
    model       parameters, plant, actuators, conditions (the declarations)
    control     controllers and their registry
    loop        the closed loop (ClosedLoop, Scenario) and the hybrid loop under flight conditions
    simulation  RK4, native, batch, compile, result
    study       schema and the section specs ([tuning], [sensitivity], [discretisation], requirement names),
                the paper's printed numbers, build (Experiment)
    analysis    metrics, requirements, runs, Monte Carlo, sensitivity, discretisation, comparison,
                the reproduction's result records (what the reports render)
    checks      the mechanical derivation checks
    reports     tables, documents, figures: they render a finished result (the reproduction's page included)
    tuning      objective, search, storage, the tune report (it renders with reports)
    bench       measurements
    application the use cases that run several analyses and hand the result to reports (reproduce)
    app         api, testing, cli, the package itself
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "workbench"

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "io", "provenance", "resources", "document"),
    ("model",),
    ("control",),
    ("loop",),
    ("simulation",),
    ("study",),
    ("analysis",),
    ("checks",),
    ("reports",),
    ("tuning",),
    ("bench",),
    ("application",),
    ("api", "testing", "cli", "__init__", "__main__"),
)
RANK = {part: k for k, parts in enumerate(LAYERS) for part in parts}

# Compatibility aliases that keep an old import path working after a move; no workbench module imports them.
ALLOWED: dict[str, frozenset[str]] = {
    "workbench.model.closed_loop": frozenset({"workbench.loop.closed_loop"}),
}


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _part(module: str) -> str:
    """The layer key of a dotted module name: its first component under ``workbench``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _is_module(name: str) -> bool:
    return (ROOT / f"{name}.py").is_file() or (ROOT / name / "__init__.py").is_file()


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported workbench module) of every import statement in ``path``, at any depth."""
    module = _module(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "workbench"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target.split(".")[0] != "workbench":
                continue
            if target == "workbench":  # from workbench import x: a subpackage, a module or a name of the package
                found += [(node.lineno, f"workbench.{a.name}" if _is_module(a.name) else "workbench") for a in node.names]
            else:
                found.append((node.lineno, target))
    return found


def _violations() -> list[str]:
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        module = _module(path)
        rank = RANK[_part(module)]
        for line, target in _imports(path):
            if RANK[_part(target)] > rank and target not in ALLOWED.get(module, frozenset()):
                out.append(f"{path.relative_to(ROOT.parent)}:{line}: {module} ({_part(module)}) imports "
                           f"{target} ({_part(target)}, a higher layer)")
    return out


def test_every_module_has_a_layer() -> None:
    parts = {_part(_module(p)) for p in ROOT.rglob("*.py")}
    assert parts <= set(RANK), f"modules outside every layer: {sorted(parts - set(RANK))}"


def test_no_import_from_a_higher_layer() -> None:
    bad = _violations()
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_aliases_are_not_imported_inside_the_package() -> None:
    users = [f"{p.relative_to(ROOT.parent)}:{line}" for p in ROOT.rglob("*.py")
             for line, target in _imports(p) if target in ALLOWED]
    assert not users, f"the compatibility aliases are for outside code only: {users}"


@pytest.mark.parametrize("source, expected", [
    ("from workbench.cli.main import main\n", ["workbench.cli.main"]),
    ("def f():\n    from workbench.reports import plots\n", ["workbench.reports"]),
    ("from workbench import api\n", ["workbench.api"]),
    ("from workbench import __version__\n", ["workbench"]),
    ("from . import plant\n", ["workbench.model"]),
    ("from ..control.base import Controller\n", ["workbench.control.base"]),
])
def test_the_reader_sees_every_kind_of_import(tmp_path: Path, source: str, expected: list[str],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """The checker itself can fail: lazy, package-level and relative imports are all read."""
    fake_root = tmp_path / "workbench"
    (fake_root / "model").mkdir(parents=True)
    (fake_root / "api.py").write_text("", encoding="utf-8")
    path = fake_root / "model" / "mod.py"
    path.write_text(source, encoding="utf-8")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake_root)
    assert [t for _, t in _imports(path)] == expected


def test_an_upward_import_is_reported(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake_root = tmp_path / "workbench"
    (fake_root / "model").mkdir(parents=True)
    (fake_root / "model" / "bad.py").write_text("def f():\n    from workbench.control.base import Controller\n",
                                                encoding="utf-8")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake_root)
    assert [v.split(": ", 1)[1] for v in _violations()] == [
        "workbench.model.bad (model) imports workbench.control.base (control, a higher layer)"]
