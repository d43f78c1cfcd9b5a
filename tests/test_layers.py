"""The package's layers: no module imports from a layer above its own.

Every ``import`` and ``from … import`` of every module under ``workbench/`` is read with ``ast``:
module level, inside functions (lazy imports) and under ``if TYPE_CHECKING:`` alike.  A module's
layer is that of its subpackage (or top-level module); imports within one layer are free.

    base        errors, io, provenance, resources, document (the document model and its renderers)
    model       parameters, plant, actuators, conditions (the declarations)
    control     controllers and their registry
    loop        the closed loop (ClosedLoop, Scenario) and the hybrid loop under flight conditions
    simulation  RK4, native, batch, compile, result
    study       schema and the section specs ([tuning], [sensitivity], [discretisation], requirement names), build
    analysis    metrics, requirements, runs, Monte Carlo, discretisation, comparison
    sensitivity the sensitivity method, its verdicts, trajectory sensitivities and their results
    reports     tables, documents, figures: they render a finished result
    tuning      objective, search, storage, the tune report (it renders with reports)
    export      the sampled controller as self-contained C, and its software-in-the-loop check
    paper       what is specific to Niu et al. 2021: its printed numbers, the derivation checks, the reproduction
    application the use cases: one typed result per command (simulate, compare, montecarlo, tune, ...)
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
    ("sensitivity",),
    ("reports",),
    ("tuning",),
    ("export",),
    ("paper",),
    ("application",),
    ("api", "testing", "cli", "__init__", "__main__"),
)
RANK = {part: k for k, parts in enumerate(LAYERS) for part in parts}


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
            if RANK[_part(target)] > rank:
                out.append(
                    f"{path.relative_to(ROOT.parent)}:{line}: {module} ({_part(module)}) imports {target} ({_part(target)}, a higher layer)"
                )
    return out


def test_every_module_has_a_layer() -> None:
    parts = {_part(_module(p)) for p in ROOT.rglob("*.py")}
    assert parts <= set(RANK), f"modules outside every layer: {sorted(parts - set(RANK))}"


def test_no_import_from_a_higher_layer() -> None:
    bad = _violations()
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


@pytest.mark.parametrize(
    "source, expected",
    [
        ("from workbench.cli.main import main\n", ["workbench.cli.main"]),
        ("def f():\n    from workbench.reports import plots\n", ["workbench.reports"]),
        ("from workbench import api\n", ["workbench.api"]),
        ("from workbench import __version__\n", ["workbench"]),
        ("from . import plant\n", ["workbench.model"]),
        ("from ..control.base import Controller\n", ["workbench.control.base"]),
    ],
)
def test_the_reader_sees_every_kind_of_import(tmp_path: Path, source: str, expected: list[str], monkeypatch: pytest.MonkeyPatch) -> None:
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
    (fake_root / "model" / "bad.py").write_text("def f():\n    from workbench.control.base import Controller\n", encoding="utf-8")
    monkeypatch.setattr(__import__(__name__), "ROOT", fake_root)
    assert [v.split(": ", 1)[1] for v in _violations()] == [
        "workbench.model.bad (model) imports workbench.control.base (control, a higher layer)"
    ]


def _module_file(module: str, root: Path) -> Path | None:
    """The file of a dotted ``workbench`` module (a package's ``__init__.py``), or None for a name in a module."""
    if module == "workbench":
        return root / "__init__.py"
    rel = Path(*module.split(".")[1:])
    return next((c for c in (root / rel.with_suffix(".py"), root / rel / "__init__.py") if c.is_file()), None)


def _edges(root: Path) -> dict[str, set[str]]:
    """Module -> the workbench modules it imports at any depth (``from a import b`` names ``a.b`` when b is a module)."""
    graph: dict[str, set[str]] = {}
    for path in sorted(root.rglob("*.py")):
        module = ".".join(("workbench", *path.relative_to(root).with_suffix("").parts))
        module = module.removesuffix(".__init__")
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names if a.name.split(".")[0] == "workbench"}
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                    source = f"{base}.{node.module}" if node.module else base
                else:
                    source = node.module or ""
                if source.split(".")[0] != "workbench":
                    continue
                for a in node.names:
                    sub = f"{source}.{a.name}"
                    targets.add(sub if _module_file(sub, root) is not None else source)
        graph[module] = {t for t in targets if t != module and _module_file(t, root) is not None}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycle() -> None:
    """No two modules import each other, directly or around a loop, lazy imports included."""
    cycles = _cycles(_edges(ROOT))
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_a_cycle_is_reported(tmp_path: Path) -> None:
    fake_root = tmp_path / "workbench"
    (fake_root / "analysis").mkdir(parents=True)
    (fake_root / "__init__.py").write_text("", encoding="utf-8")
    (fake_root / "analysis" / "__init__.py").write_text("", encoding="utf-8")
    (fake_root / "analysis" / "a.py").write_text("from workbench.analysis import b\n", encoding="utf-8")
    (fake_root / "analysis" / "b.py").write_text("def f():\n    from workbench.analysis.a import g\n", encoding="utf-8")
    (fake_root / "analysis" / "c.py").write_text("from workbench.analysis.a import g\n", encoding="utf-8")
    assert _cycles(_edges(fake_root)) == [["workbench.analysis.a", "workbench.analysis.b"]]
