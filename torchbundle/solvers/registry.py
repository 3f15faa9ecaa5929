"""The solver methods by name: one protocol, one table.

A method is a function that minimises one scene,
``solve(model, q0, *, gtol, max_iter, time_limit, callback, on_nonfinite, **options) -> Result``,
registered once with :func:`register`; :func:`torchbundle.minimize`, the
command line's ``solver.method`` choices and ``auto`` read this table, so a
new method is one ``register`` call beside its code (and, for the command
line, a ``conf/solver/<name>.yaml`` if it should be a config group option).

The iterative methods themselves are written as a state plus a step, as
jax-md writes its minimisers: :mod:`.batched` (``lbfgs_fns``) and
:mod:`.krylov` (``init``/``step``); ``solve`` is the loop around them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Method:
    """``name``; ``solve`` (one scene, see the module); ``algorithm`` (one
    line for the docs); ``options``: the extra keyword arguments of
    :func:`torchbundle.minimize` it takes (``coordinates``, ``memory_limit``)."""

    name: str
    solve: Callable
    algorithm: str
    options: tuple[str, ...] = ()


_TABLE: dict[str, Method] = {}


def register(method: Method) -> Method:
    if not method.name.isidentifier():
        raise ValueError(f"a method name must be an identifier, got {method.name!r}")
    if method.name in _TABLE or method.name == "auto":
        raise ValueError(f"method {method.name!r} is registered already")
    _TABLE[method.name] = method
    return method


def get(name: str) -> Method:
    try:
        return _TABLE[name]
    except KeyError:
        raise ValueError(f"method must be one of {names()}, got {name!r}") from None


def names() -> tuple[str, ...]:
    """``"auto"`` and every registered method, in registration order."""
    return ("auto",) + tuple(_TABLE)
