"""The built wheel carries the configs (and the data they name), so an
installed torchbundle runs ``python -m torchbundle`` from any folder."""
import ast
import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_wheel_contains_every_config(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                          "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    (wheel,) = tmp_path.glob("torchbundle-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    conf = ROOT / "torchbundle" / "conf"
    wanted = sorted(p.relative_to(ROOT).as_posix() for p in conf.rglob("*") if p.suffix in (".yaml", ".csv"))
    assert len(wanted) > 40 and "torchbundle/conf/config.yaml" in wanted
    assert "torchbundle/conf/experiment/thesis/fig8_3_torsional.yaml" in wanted
    missing = [w for w in wanted if w not in names]
    assert not missing, f"not in the wheel: {missing}"
    assert "torchbundle/app/main.py" in names and "torchbundle/_version.py" in names
    entry = [n for n in names if n.endswith("entry_points.txt")]
    text = zipfile.ZipFile(wheel).read(entry[0]).decode()
    assert "torchbundle = torchbundle.app.main:main" in text
    assert "torchbundle-collect = torchbundle.app.collect:main" in text


#: Standard-library names newer than some Python, by the version that added them (names that
#: are common words, such as 3.12's itertools.batched and typing.override, are left out).
NEWER_NAMES = {"add_note": (3, 11), "tomllib": (3, 11), "ExceptionGroup": (3, 11), "StrEnum": (3, 11),
               "TaskGroup": (3, 11), "Self": (3, 11)}


def python_floor() -> tuple[int, int]:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    major, minor = re.fullmatch(r">=\s*(\d+)\.(\d+)", meta["requires-python"]).groups()
    return int(major), int(minor)


def names_used(tree: ast.AST) -> set[str]:
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            out.add(node.attr)
        elif isinstance(node, ast.Name):
            out.add(node.id)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            out.update(a.name.split(".")[0] for a in node.names)
            out.add((getattr(node, "module", None) or "").split(".")[0])
    return out


def test_requires_python_covers_what_the_code_uses():
    """The declared floor parses every file and has every standard-library
    name the package and its tests use (issue 23 item 9: ``>=3.10`` with
    ``add_note``, a 3.11 method); the README states the same floor."""
    floor = python_floor()
    assert sys.version_info[:2] >= floor
    too_new = {}
    for path in sorted((ROOT / "torchbundle").rglob("*.py")) + sorted((ROOT / "tests").glob("*.py")):
        tree = ast.parse(path.read_text(), str(path), feature_version=floor)
        for name in names_used(tree):
            if NEWER_NAMES.get(name, floor) > floor:
                too_new.setdefault(name, []).append(path.relative_to(ROOT).as_posix())
    assert not too_new, f"requires-python >={floor[0]}.{floor[1]} lacks: {too_new}"
    assert f"Python ≥ {floor[0]}.{floor[1]}" in (ROOT / "README.md").read_text()
