"""The private APIs of torch and Hydra that torchbundle uses, all of them here.

* ``torch._inductor.compile`` and ``torch.fx.experimental.proxy_tensor.make_fx``:
  :func:`torchbundle.compile`'s traced energy-and-gradient graph;
* ``torch._inductor.runtime.cache_dir_utils.cache_dir``: inductor's on-disk
  cache, where the markers of :func:`torchbundle.compiling.is_warm` live;
* ``torch._dynamo.config.recompile_limit``: raised once for the process;
* ``hydra._internal.utils.get_args_parser``: Hydra's command-line parser, read
  by the start-up checks (:func:`torchbundle.app.main.precheck`).

Private APIs change without notice. Each accessor checks that its API is
there; where it is not, the caller takes a fallback and one warning per
process (logger ``torchbundle._compat``) names what is missing, the
installed version against the range torchbundle declares, and what happens
instead. The floors (pyproject.toml) are the releases that have every one.
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch

log = logging.getLogger(__name__)

TORCH_FLOOR = (2, 7)  # torch._dynamo.config.recompile_limit (renamed from cache_size_limit in 2.7)
HYDRA_RANGE = ((1, 3), (1, 4))  # hydra-core>=1.3,<1.4
_WARNED: set[str] = set()


def version(text: str) -> tuple[int, int]:
    """``(major, minor)`` of a version string: ``"2.13.0+cpu"`` -> ``(2, 13)``."""
    parts = (text.split("+")[0].split(".") + ["0"])[:2]
    return tuple(int("".join(c for c in p if c.isdigit()) or 0) for p in parts)


def _torch() -> str:
    v = torch.__version__
    return f"torch {v}" + (f", below torchbundle's floor {TORCH_FLOOR[0]}.{TORCH_FLOOR[1]}"
                           if version(v) < TORCH_FLOOR else "")


def _hydra() -> str:
    import hydra

    v, (lo, hi) = hydra.__version__, HYDRA_RANGE
    inside = lo <= version(v) < hi
    return f"hydra-core {v}" + ("" if inside else f", outside torchbundle's range >={lo[0]}.{lo[1]},<{hi[0]}.{hi[1]}")


def fallback(api: str, cause: str, instead: str) -> None:
    """Log, once per process for each ``api``, that it failed and what is done instead."""
    if api in _WARNED:
        return
    _WARNED.add(api)
    log.warning("%s: %s; %s", api, cause, instead)


def inductor_tracer():
    """``(make_fx, inductor_compile, GuardOnDataDependentSymNode)``, or None
    (with a warning) where this torch lacks one of them."""
    try:
        from torch._inductor import compile as inductor_compile
        from torch.fx.experimental.proxy_tensor import make_fx
        from torch.fx.experimental.symbolic_shapes import GuardOnDataDependentSymNode
    except ImportError as exc:
        fallback("torch._inductor.compile / make_fx", f"{exc} ({_torch()})",
                 "tb.compile goes through torch.compile (dynamo) instead, with its guards at every call")
        return None
    return make_fx, inductor_compile, GuardOnDataDependentSymNode


def inductor_cache_dir() -> Path | None:
    """Inductor's on-disk cache folder, or None (with a warning)."""
    try:
        from torch._inductor.runtime.cache_dir_utils import cache_dir
    except ImportError as exc:
        fallback("torch._inductor.runtime.cache_dir_utils", f"{exc} ({_torch()})",
                 "tb.compiling.is_warm sees only this process's graphs")
        return None
    return Path(cache_dir())


def raise_recompile_limit(limit: int, config=None) -> None:
    """Raise dynamo's per-function recompile limit to at least ``limit`` for the
    process, never lower it. ``config``: dynamo's config (default ``torch._dynamo.config``)."""
    config = torch._dynamo.config if config is None else config
    name = "recompile_limit" if hasattr(config, "recompile_limit") else None
    if name is None:
        old = hasattr(config, "cache_size_limit")
        fallback("torch._dynamo.config.recompile_limit", f"no such setting ({_torch()})",
                 "raised cache_size_limit, its name before torch 2.7, instead" if old else
                 "the limit stays dynamo's own: a process that compiles models of many shapes may fail")
        name = "cache_size_limit" if old else None
    if name is not None and getattr(config, name) < limit:
        setattr(config, name, limit)


def hydra_args_parser():
    """Hydra's ``argparse`` parser of its command line, or None (with a warning)."""
    try:
        from hydra._internal.utils import get_args_parser
    except ImportError as exc:
        fallback("hydra._internal.utils.get_args_parser", f"{exc} ({_hydra()})",
                 "the start-up checks are skipped: a bad config fails in the run, after its folder is made")
        return None
    return get_args_parser()
