"""Write docs/api.md, the public API of torchbundle, from its docstrings.

    python docs/make_api.py          # rewrite docs/api.md
    python docs/make_api.py --check  # exit 1 if docs/api.md is out of date

What is public: the names in ``torchbundle.__all__``, and for each module
among them the names in that module's ``__all__``; a class brings its public
methods and properties. Each entry is the signature and the first paragraph
of the docstring. tests/test_api.py fails when the page is out of date.
"""
from __future__ import annotations

import inspect
import re
import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # document the source tree this page belongs to, not another installed copy
import torchbundle as tb  # noqa: E402

PAGE = ROOT / "docs" / "api.md"
MODULE_PROTOCOL = {"forward", "extra_repr"}  # torch.nn.Module's hooks, not API of their own

HEADER = """# The public API

Generated from the docstrings by `python docs/make_api.py`; do not edit by
hand (`tests/test_api.py` fails when this page is out of date). Public means
listed here: `torchbundle.__all__`, and the `__all__` of each module in it.
Any other name, and every name with a leading underscore, is internal and
may change without notice. `torchbundle.lattice`, `.boundary` and `.model`
are the homes of classes exported at the top level, not namespaces of their
own; the command line (`torchbundle.app`) is documented in docs/cli.md.

Names kept for earlier code, outside `__all__`:

- `tb.compile` is `tb.compile_model` (left out of `__all__`, so that
  `from torchbundle import *` does not hide Python's builtin `compile`);
- `tb.fit(...)` and `tb.continuation(...)` call `tb.fit.fit(...)` and
  `tb.continuation.continuation(...)`: the names are the modules (so that
  `import torchbundle.fit as m` gives the module), and the modules can be called.
"""


def summary(obj) -> str:
    """The first paragraph of ``obj``'s own docstring, on one line ("" without one)."""
    doc = obj.__doc__ if isinstance(obj, (type, types.ModuleType, property)) or callable(obj) else None
    doc = inspect.cleandoc(doc or "")
    return " ".join(doc.split("\n\n")[0].split())


def signature(name: str, obj) -> str:
    try:
        sig = str(_signature(obj))
    except (TypeError, ValueError):
        return name
    return name + re.sub(r" at 0x[0-9a-f]+", "", sig)  # no addresses: the page must not change run to run


def _signature(obj) -> inspect.Signature:
    """With the annotations as types where they resolve (the modules use postponed annotations)."""
    try:
        return inspect.signature(obj, eval_str=True)
    except (NameError, TypeError, AttributeError, SyntaxError):
        return inspect.signature(obj)


def kind(obj) -> str:
    if isinstance(obj, types.ModuleType):
        return "module"
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    return "function" if callable(obj) else f"constant ({type(obj).__name__})"


def entry(qualname: str, obj, seen: dict) -> list[str]:
    """The lines of one name: its signature, kind and summary; an alias names what it repeats."""
    if id(obj) in seen and not isinstance(obj, (int, float, str, tuple)):
        return [f"- `{qualname}`: the same as `{seen[id(obj)]}`"]
    seen[id(obj)] = qualname
    head = f"`{signature(qualname, obj)}`" if kind(obj) in ("function", "class", "exception") else f"`{qualname}`"
    text = summary(obj) if not kind(obj).startswith("constant") else ""
    lines = [f"- {head} ({kind(obj)})" + (f": {text}" if text else "")]
    if inspect.isclass(obj):
        lines += [f"  - {line[2:]}" for line in members(qualname, obj)]
    return lines


def members(qualname: str, cls) -> list[str]:
    """The public methods and properties a class defines itself (not those of nn.Module or object)."""
    out = []
    for name, value in vars(cls).items():
        if name.startswith("_") or name in MODULE_PROTOCOL:
            continue
        raw = value.__func__ if isinstance(value, (staticmethod, classmethod)) else value
        if isinstance(raw, property) or inspect.isfunction(raw):
            head = f"`.{name}`" if isinstance(raw, property) else f"`.{signature(name, raw)}`"
            text = summary(raw)
            out.append(f"- {head}" + (f": {text}" if text else ""))
    return out


def module_section(name: str, mod, seen: dict) -> list[str]:
    lines = [f"## `tb.{name}`", "", summary(mod), ""]
    for sub in mod.__all__:
        lines += entry(f"tb.{name}.{sub}", getattr(mod, sub), seen)
    return lines + [""]


def render() -> str:
    seen: dict = {}
    top = [n for n in tb.__all__ if not isinstance(getattr(tb, n), types.ModuleType)]
    mods = [n for n in tb.__all__ if isinstance(getattr(tb, n), types.ModuleType)]
    lines = [HEADER, "## `import torchbundle as tb`", ""]
    for n in top:
        lines += entry(f"tb.{n}", getattr(tb, n), seen)
    lines.append("")
    for n in mods:
        lines += module_section(n, getattr(tb, n), seen)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str]) -> int:
    text = render()
    if "--check" in argv:
        current = PAGE.read_text() if PAGE.exists() else ""
        if current != text:
            print(f"{PAGE} is out of date: run python docs/make_api.py", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
