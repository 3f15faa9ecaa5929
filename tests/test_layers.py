"""The package's layers (issue 23, item 6).

Lowest first: base utilities -> lattice -> geometry -> energy -> model ->
solvers -> studies -> output -> app. A module imports from its own layer and
the layers below it, never above, at the top of a file or inside a function
alike; and no two modules import each other (a circle), across sub-packages.
The version lives in a leaf module."""
import ast
from pathlib import Path

import pytest

import torchbundle

PKG = Path(torchbundle.__file__).resolve().parent

#: (layer, the modules in it, dotted below torchbundle; a sub-package stands for its modules).
LAYERS = [
    ("base", ["_checks", "_optional", "_version", "_compat", "_modules", "defaults"]),
    ("lattice", ["lattice"]),
    ("geometry", ["geometry"]),
    ("energy", ["energy", "boundary"]),
    ("model", ["model", "compiling", "testing"]),
    ("solvers", ["solvers"]),
    ("studies", ["stability", "continuation", "twist", "fit", "implicit", "analysis"]),
    ("output", ["render", "io", "analysis.plots"]),
    # the package root re-exports every layer: only the application may import it
    ("app", ["app", "__main__", ""]),
]

#: Upward imports still to go, (module, target): the output code of the fit and twist studies
#: (the recovery study's JSON and figure, the torque plot) moves to the application's jobs with
#: issue 23 item 4. An entry that is gone must leave this list (test below).
PENDING = {("fit", "io"), ("fit", "analysis.plots"), ("twist", "analysis.plots")}


def _module(path: Path) -> str:
    """``path``'s dotted name below the package ("" for the package root)."""
    parts = list(path.relative_to(PKG).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_module(name: str) -> bool:
    p = PKG.joinpath(*name.split(".")) if name else PKG
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _imports(src: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``src`` (the source of ``module``,
    dotted below the package), inside functions too; package modules as
    dotted names below the package, others (torch, ...) as ``"~name"``."""
    base = module.split(".") if module else []
    if not is_package:
        base = base[:-1]
    out = []
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, _local(a.name)) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = base[: len(base) - node.level + 1]
                mod = ".".join(up + ([node.module] if node.module else []))
            else:
                mod = _local(node.module or "")
            for a in node.names:
                sub = f"{mod}.{a.name}".lstrip(".")
                out.append((node.lineno, sub if not mod.startswith("~") and _is_module(sub) else mod))
    return out


def _local(name: str) -> str:
    if name == "torchbundle" or name.startswith("torchbundle."):
        return name[len("torchbundle."):]
    return "~" + name


def _layer(module: str) -> int | None:
    """The index in LAYERS of ``module``: of the longest entry that names it or a package above it."""
    found = [(len(n), i) for i, (_, names) in enumerate(LAYERS) for n in names
             if module == n or (n and module.startswith(n + "."))]
    return max(found)[1] if found else None


def _sources():
    for path in sorted(PKG.rglob("*.py")):
        yield _module(path), path.name == "__init__.py", path.read_text()


def _upward(module: str, is_package: bool, src: str) -> list[tuple[int, str]]:
    """``(line, target)`` of every import in ``src`` of a module above ``module``'s layer."""
    own = _layer(module)
    found = [(line, t) for line, t in _imports(src, module, is_package) if not t.startswith("~") and _layer(t) > own]
    return list(dict.fromkeys(found))


def _violations(module: str, is_package: bool, src: str) -> list[str]:
    return [f"torchbundle.{module}:{line} ({LAYERS[_layer(module)][0]}) imports torchbundle.{t} "
            f"({LAYERS[_layer(t)][0]})" for line, t in _upward(module, is_package, src) if (module, t) not in PENDING]


def test_every_module_has_a_layer():
    assert [m for m, _, _ in _sources() if _layer(m) is None] == []


def test_no_module_imports_a_layer_above_its_own():
    offenders = [v for m, pkg, src in _sources() for v in _violations(m, pkg, src)]
    assert not offenders, "\n".join(offenders)


def test_pending_upward_imports_are_still_there():
    seen = {(m, t) for m, pkg, src in _sources() for _, t in _upward(m, pkg, src)}
    assert PENDING - seen == set(), "fixed: remove these from PENDING"


def _graph() -> dict[str, set[str]]:
    """module -> the package modules it imports (a sub-package's own files are one unit: the
    imports inside ``solvers`` are its own business)."""
    unit = lambda m: m.split(".")[0] if m.split(".")[0] in ("solvers", "energy", "app") else m  # noqa: E731
    graph: dict[str, set[str]] = {}
    for m, pkg, src in _sources():
        targets = {unit(t) for _, t in _imports(src, m, pkg) if not t.startswith("~")}
        graph.setdefault(unit(m), set()).update(targets - {unit(m)})
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every pair or longer circle of ``graph``, as the path that closes it."""
    out, done = [], set()

    def visit(node, path):
        if node in path:
            out.append(path[path.index(node):] + [node])
            return
        if node in done:
            return
        for nxt in sorted(graph.get(node, ())):
            visit(nxt, path + [node])
        done.add(node)

    for node in sorted(graph):
        visit(node, [])
    return out


def test_no_circle_between_modules():
    # the package root imports everything and is imported by the app: leave it out
    graph = {m: t - {""} for m, t in _graph().items() if m != ""}
    assert _circles(graph) == []


def test_the_checks_see_what_they_guard():
    # A check that missed imports would pass vacuously: these sources break the layers.
    inside = "def f():\n    from ..implicit import attach\n"
    assert _imports(inside, "solvers.dispatch") == [(2, "implicit")]
    assert _violations("solvers.dispatch", False, inside) == [
        "torchbundle.solvers.dispatch:2 (solvers) imports torchbundle.implicit (studies)"]
    assert _violations("energy", True, "def g():\n    from .. import testing\n")
    assert _violations("stability", False, "import torchbundle.analysis.plots\n")
    assert _violations("model", False, "from torchbundle import minimize\n")  # the root: app only
    assert not _violations("analysis.plots", False, "from .classify import LABELS\nfrom .. import render\n")
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert _layer("analysis.plots") > _layer("analysis.classify") > _layer("solvers.newton") > _layer("model")


def test_minimize_implicit_is_handed_in_by_the_study(monkeypatch):
    # minimize(implicit=True) attaches through tb.implicit without importing it (dispatch.use_attach)
    from torchbundle import implicit
    from torchbundle.solvers import dispatch

    assert dispatch._ATTACH is implicit._attach_result
    monkeypatch.setattr(dispatch, "_ATTACH", None)
    model = torchbundle.Model(torchbundle.CartesianLattice(1, 1, 3, 1.0), [torchbundle.Bending()])
    with pytest.raises(RuntimeError, match="needs torchbundle.implicit"):
        torchbundle.minimize(model, model.initial_state(0), implicit=True)


def test_library_never_imports_the_app_layer():
    offenders = [f"torchbundle.{m}:{line} imports torchbundle.{t}" for m, pkg, src in _sources()
                 if m.split(".")[0] not in ("app", "__main__", "") for line, t in _imports(src, m, pkg)
                 if t == "app" or t.startswith("app.")]
    assert not offenders, "\n".join(offenders)


def test_the_scanner_sees_relative_and_absolute_imports():
    mods = [t for _, t in _imports((PKG / "energy" / "springs.py").read_text(), "energy.springs")]
    assert "geometry" in mods and "~torch" in mods
    assert "app.main" in [t for _, t in _imports((PKG / "__main__.py").read_text(), "__main__")]


def test_version_from_a_leaf_module():
    from torchbundle import _version

    assert torchbundle.__version__ == _version.__version__
    src = (PKG / "_version.py").read_text()
    assert not [n for n in ast.walk(ast.parse(src)) if isinstance(n, (ast.Import, ast.ImportFrom))]
    for name in ("io.py", "app/cli.py"):
        tree = ast.parse((PKG / name).read_text())
        homes = [n.module for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and any(a.name == "__version__" for a in n.names)]
        assert homes and set(homes) == {"_version"}, name  # from the leaf, not the package root
