"""The public API (issue 23, item 11): a complete ``__all__``, modules that are
not shadowed by functions, no builtin hidden, and docs/api.md up to date."""
import builtins
import importlib.util
import inspect
import types
from pathlib import Path

import pytest

import torchbundle as tb

ROOT = Path(__file__).resolve().parents[1]
#: Submodules whose public names are all at the top level (or the command line's):
#: they are homes, not namespaces of their own, and stay out of __all__.
HOMES = {"lattice", "boundary", "model", "app"}


def _make_api():
    spec = importlib.util.spec_from_file_location("make_api", ROOT / "docs" / "make_api.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_api_page_is_up_to_date():
    assert (ROOT / "docs" / "api.md").read_text() == _make_api().render(), "run python docs/make_api.py"


def test_the_page_lists_every_public_name():
    page = (ROOT / "docs" / "api.md").read_text()
    for name in tb.__all__:
        assert f"`tb.{name}" in page, name
    for sub in ("fit.FitResult", "continuation.Step", "stability.critical_load", "implicit.attach"):
        assert f"`tb.{sub}" in page, sub


def test_all_is_complete_and_exists():
    assert len(tb.__all__) == len(set(tb.__all__))
    assert [n for n in tb.__all__ if not hasattr(tb, n)] == []
    public = {n for n, v in vars(tb).items() if not n.startswith("_") and getattr(v, "__module__", "").startswith(
        "torchbundle") and (inspect.isclass(v) or inspect.isfunction(v))}
    assert public - set(tb.__all__) == {"compile"}  # kept, left out on purpose (test below)
    modules = {n for n, v in vars(tb).items() if isinstance(v, types.ModuleType) and not n.startswith(("_", "@"))}
    assert modules - set(tb.__all__) <= HOMES
    assert not HOMES & set(tb.__all__)


def test_every_public_module_has_its_own_all():
    for name in tb.__all__:
        mod = getattr(tb, name)
        if isinstance(mod, types.ModuleType):
            assert [n for n in mod.__all__ if not hasattr(mod, n)] == [], name


def test_star_import_hides_no_builtin():
    ns = {}
    exec("from torchbundle import *", ns)
    assert set(ns) - {"__builtins__"} == set(tb.__all__)
    assert [n for n in tb.__all__ if hasattr(builtins, n)] == []


def test_compile_model_is_the_old_compile():
    assert tb.compile_model is tb.compile is tb.compiling.compile_model
    assert "compile_model" in tb.__all__ and "compile" not in tb.__all__


@pytest.mark.parametrize("name", ["fit", "continuation"])
def test_modules_are_not_shadowed_and_stay_callable(name, monkeypatch):
    import importlib
    import sys

    mod = importlib.import_module(f"torchbundle.{name}")
    assert isinstance(mod, types.ModuleType) and mod is sys.modules[f"torchbundle.{name}"] is getattr(tb, name)
    exec(f"import torchbundle.{name} as m", ns := {})
    assert ns["m"] is mod
    assert inspect.signature(getattr(tb, name)) == inspect.signature(getattr(mod, name))
    monkeypatch.setattr(mod, name, lambda *a, **k: ("called", a, k))
    assert getattr(tb, name)(1, x=2) == ("called", (1,), {"x": 2})  # tb.fit(...) still calls the function


def test_the_page_has_no_addresses():
    # a repr with an address would make the page change on every run
    assert " at 0x" not in _make_api().render()


def test_check_mode_sees_a_stale_page(tmp_path, monkeypatch):
    api = _make_api()
    monkeypatch.setattr(api, "PAGE", tmp_path / "api.md")
    (tmp_path / "api.md").write_text("stale\n")
    assert api.main(["--check"]) == 1
    assert api.main([]) == 0 and api.main(["--check"]) == 0
