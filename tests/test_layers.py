"""The package's layers: the library (torchbundle/*) never imports the
application layer (torchbundle/app), and the version lives in a leaf module."""
import ast
from pathlib import Path

import torchbundle

PKG = Path(torchbundle.__file__).resolve().parent


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module an ``import``/``from`` in ``path`` names, absolute
    (relative imports resolved against the file's package)."""
    rel = path.relative_to(PKG.parent).with_suffix("")
    pkg_parts = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[: len(pkg_parts) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def test_library_never_imports_the_app_layer():
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        if "app" in path.relative_to(PKG).parts or path.name == "__main__.py":
            continue
        for lineno, mod in _imports(path):
            if mod == "torchbundle.app" or mod.startswith("torchbundle.app."):
                offenders.append(f"{path.relative_to(PKG.parent)}:{lineno} imports {mod}")
    assert not offenders, "\n".join(offenders)


def test_the_scanner_sees_relative_and_absolute_imports(tmp_path, monkeypatch):
    # The check above would pass vacuously if the scanner missed imports: it must see both forms.
    f = PKG / "energy" / "springs.py"
    mods = [m for _, m in _imports(f)]
    assert "torchbundle.geometry" in mods and "torch" in mods
    main = [m for _, m in _imports(PKG / "__main__.py")]
    assert "torchbundle.app.main" in main


def test_version_from_a_leaf_module():
    from torchbundle import _version

    assert torchbundle.__version__ == _version.__version__
    src = (PKG / "_version.py").read_text()
    assert not [n for n in ast.walk(ast.parse(src)) if isinstance(n, (ast.Import, ast.ImportFrom))]
    for name in ("io.py", "app/cli.py"):
        mods = [m for _, m in _imports(PKG / name)]
        assert "torchbundle.__version__" not in mods, name
