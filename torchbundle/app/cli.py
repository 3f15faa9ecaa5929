"""The command line: ``python -m torchbundle`` (Hydra) calls :func:`run`.

:func:`run` is a plain function of a composed config, so tests and other
code call it too. The helpers :func:`build_lattice`, :func:`build_model`,
:func:`solve_scene` and :func:`write_outputs` are the pieces analysis jobs
(``job=pkg.module.fn``) reuse. :func:`validate` checks a config before
anything is written (:class:`ConfigError` names the key); the scene is built
by Hydra's ``instantiate`` of the config's ``_target_`` nodes.

Every run writes, in its output directory: ``result.npz`` (q, nodes,
energies, config, version; :func:`torchbundle.load_result` reads it),
``bundle.vtm`` (ParaView; with the render extra), ``bundle.png`` (the
figure, unless ``render=off``), and last ``summary.json``, whose
presence marks a complete run. Its ``status`` is ``converged``,
``not_converged`` or ``saddle``; a run that is not converged still exits 0
(the run completed and its files are valid), ends its log with a WARNING,
and is re-run by ``resume=true`` (``resume=all`` skips it).
"""
from __future__ import annotations

import hashlib
import logging
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from .. import IterationInfo, Result, minimize  # the package root's names (the solvers' home may move)
from .._checks import is_integer, is_real
from .._version import __version__
from ..boundary import BoundaryCondition, Pinned
from ..energy import EnergyTerm
from ..io import remove_stale_temporaries, save_solve, write_json
from ..lattice import Lattice, TriangulatedLattice
from ..model import Model, _check_coefficients_fit
from . import config as _config
from .lock import holding

log = logging.getLogger("torchbundle")

#: The packaged configs (``torchbundle/conf``).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

#: Load and material symbols that :func:`build_model` takes as overrides.
LOAD_KEYS = ("nx", "ny", "nz", "np", "nrot")
MATERIAL_KEYS = ("b_int", "b_ext", "k", "k_diag", "c1", "c2", "c3")
#: Keys that do not change a scene's result (left out of its config hash).
_HASH_EXCLUDE = ("resume", "threads", "outdir")


# -- building ---------------------------------------------------------------
class ConfigError(ValueError):
    """A config value that cannot make a run. ``key`` is the dotted config key
    (``lattice.l``); the message starts with it and says what is allowed."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(f"{key}: {message}" if key else message)


def _lattice_node(cfg):
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    return cfg.lattice if "lattice" in cfg else cfg


def resolve_path(p) -> Path:
    """A data path: absolute, else from the working directory (Hydra's
    original one), else from the packaged config folder ``torchbundle/conf``
    (which holds ``data/jittered_fascicle.csv``)."""
    path = Path(str(p)).expanduser()
    if path.is_absolute():
        return path
    try:
        from hydra.utils import to_absolute_path

        cand = Path(to_absolute_path(str(path)))
    except ValueError:  # Hydra not initialised
        cand = Path.cwd() / path
    if cand.exists():
        return cand
    return CONF_DIR / path


def read_points(path) -> tuple[np.ndarray, np.ndarray | None]:
    """(y, z) points (F, 2) and an optional stiff mask (F,) from a CSV file.

    Rows are ``y, z`` or ``y, z, stiff`` (0/1); ``#`` comments are skipped,
    and so is a first line ``y,z`` or ``y,z,stiff`` (any other header is an
    error: ``z,y`` would otherwise be read as ``y,z``).
    """
    path = resolve_path(path)
    if not path.is_file():
        raise ValueError(f"lattice.points_file: no such file {path}")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            if rows:
                raise ValueError(f"lattice.points_file: {path} line {lineno} is not numbers: {line!r}") from None
            _check_header(path, lineno, cells)
            continue
        if len(vals) not in (2, 3):
            raise ValueError(f"lattice.points_file: {path} line {lineno} has {len(vals)} columns; "
                             f"expected y, z or y, z, stiff")
        rows.append(vals)
    if not rows:
        raise ValueError(f"lattice.points_file: {path} holds no (y, z) rows")
    widths = {len(r) for r in rows}
    if len(widths) > 1:
        raise ValueError(f"lattice.points_file: {path} mixes rows of 2 and 3 columns")
    arr = np.array(rows, dtype=np.float64)
    stiff = arr[:, 2] != 0 if arr.shape[1] == 3 else None
    return arr[:, :2], stiff


def _check_header(path, lineno: int, cells: list[str]) -> None:
    if [c.lower() for c in cells] not in (["y", "z"], ["y", "z", "stiff"]):
        raise ValueError(f"lattice.points_file: {path} line {lineno}: the header {','.join(cells)!r} is not "
                         f"'y,z' or 'y,z,stiff' (the columns are read in that order)")


def triangulated_lattice(points_file, n: int, length: float) -> TriangulatedLattice:
    """The ``_target_`` of ``lattice=triangulated``: a :class:`TriangulatedLattice`
    of the points (and stiff mask) in the CSV ``points_file`` (:func:`read_points`).
    A cross-section it refuses (collinear, near-duplicate points) names the file."""
    if points_file is None:
        raise ValueError("points_file: a triangulated lattice needs a CSV of (y, z) points "
                         "(lattice.points_file=path/to/points.csv)")
    pts, stiff = read_points(points_file)
    try:
        return TriangulatedLattice(pts, n, length, stiff=stiff)
    except ValueError as exc:
        raise ValueError(f"lattice.points_file: {resolve_path(points_file)}: {exc}") from None


def _raw(node, key):
    """The unresolved value of ``node[key]`` (an interpolation's text)."""
    try:
        return OmegaConf.to_container(node, resolve=False).get(key)
    except Exception:
        return None


def _config_key(node, path: str, arg: str) -> str:
    """The config key a constructor argument ``arg`` of the node at ``path``
    comes from: the interpolated key (``material.k`` for ``k: ${material.k}``),
    else ``path.arg``."""
    raw = _raw(node, arg)
    if isinstance(raw, str) and raw.startswith("${") and raw.endswith("}") and ":" not in raw:
        return raw[2:-1]
    return f"{path}.{arg}" if path else arg


def _instantiate(node, path: str, **kwargs):
    """``hydra.utils.instantiate(node, **kwargs)``; a bad value becomes a
    :class:`ConfigError` naming the config key (the library names its Python
    argument: ``l must be >= 1`` from ``lattice.l``)."""
    from hydra.errors import InstantiationException
    from hydra.utils import instantiate

    if not (isinstance(node, DictConfig) and "_target_" in node):
        raise ConfigError(path, f"must be a mapping with a _target_ (e.g. {{_target_: mypackage.MyTerm, "
                                f"coef: 1.0}}), got {node!r}")
    try:
        return instantiate(node, **kwargs)
    except InstantiationException as exc:
        cause = exc.__cause__ if exc.__cause__ is not None else exc
        if isinstance(cause, (ValueError, TypeError)):
            msg = str(cause)
            arg = msg.split(" ", 1)[0].split(":", 1)[0].split("(", 1)[0]
            if arg.startswith(f"{path}.") and msg.startswith(f"{arg}: "):  # the message names its key already
                raise ConfigError(arg, msg[len(arg) + 2:]) from None
            if arg in node:
                raise ConfigError(_config_key(node, path, arg), msg) from None
            raise ConfigError(path, f"{node.get('_target_')}: {msg}") from None
        raise ConfigError(path, f"cannot instantiate {node.get('_target_')!r}: {str(exc).splitlines()[0]}") from None


def build_lattice(cfg) -> Lattice:
    """The lattice of ``cfg.lattice`` (or of a lattice node itself), by
    ``instantiate`` of its ``_target_``."""
    lat = _lattice_node(cfg)
    if "_target_" not in lat:
        raise ConfigError("lattice", "needs a _target_ (choose an option: lattice=axisymmetric, cartesian, "
                                     "triangulated or hexagonal)")
    for k in lat:
        if OmegaConf.is_missing(lat, k):
            raise ConfigError(f"lattice.{k}", f"must be set (lattice.{k}=...)")
    lattice = _instantiate(lat, "lattice")
    if not isinstance(lattice, Lattice):
        raise ConfigError("lattice._target_", f"{lat._target_} made a {type(lattice).__name__}, not a Lattice")
    return lattice


def _dtype(cfg) -> torch.dtype:
    name = str(_config.plain(cfg.get("dtype", "float64")))
    if name not in _config.DTYPES:
        raise ConfigError("dtype", f"must be one of {', '.join(_config.DTYPES)}, got {name!r}")
    return getattr(torch, name)


def _nonzero(v) -> bool:
    if isinstance(v, torch.Tensor):
        return bool((v != 0).any())
    return v is not None and float(v) != 0.0


#: Symbols :func:`build_model` takes as overrides, and the config key each stands for.
SYMBOL_KEYS = {**{k: f"loads.{k}" for k in LOAD_KEYS}, **{k: f"material.{k}" for k in MATERIAL_KEYS},
               "twist": "bc.twist"}


def _symbol_kwargs(node, overrides: dict) -> dict:
    """The constructor arguments of ``node`` that interpolate a symbol's config
    key (``force: ${loads.nx}``), set to that symbol's override value."""
    raw = OmegaConf.to_container(node, resolve=False)
    key_of = {v: k for k, v in SYMBOL_KEYS.items()}
    out = {}
    for arg, val in raw.items():
        if isinstance(val, str) and val.startswith("${") and val.endswith("}"):
            sym = key_of.get(val[2:-1])
            if sym is not None and sym in overrides:
                out[arg] = overrides[sym]
    return out


def extra_terms(cfg) -> list[EnergyTerm]:
    """Instantiate ``cfg.terms`` (``_target_`` nodes) as energy terms."""
    out = []
    for i, node in enumerate(cfg.get("terms", []) or []):
        if not (isinstance(node, DictConfig) and "_target_" in node):
            raise ValueError(f"terms[{i}] must be a mapping with a _target_ (e.g. "
                             f"{{_target_: mypackage.MyTerm, coef: 1.0}}), got {node!r}")
        term = _instantiate(node, f"terms[{i}]")
        if not isinstance(term, EnergyTerm):
            raise TypeError(f"terms[{i}]: {node._target_} made a {type(term).__name__}, not an EnergyTerm")
        out.append(term)
    return out


def _compatible(term: EnergyTerm, node, path: str, lattice: Lattice) -> None:
    supports = getattr(term, "supports", None)
    if supports and lattice.kind not in supports and not term.is_zero():
        keys = [_config_key(node, path, a) for a in node if a != "_target_"]
        keys = [k for k in keys if k.startswith("loads.")] or [path]
        hint = {"pinch": "; use loads.np (radial pinch) on a round lattice",
                "radial_pinch": "; use loads.ny/loads.nz (pinch) on a cartesian lattice"}.get(term.name, "")
        raise ConfigError("/".join(keys), f"{term.name} acts on the {' or '.join(supports)} lattices only, "
                                          f"not lattice={lattice.kind}{hint}")


def _fits(term, node, path: str, dtype) -> None:
    """A coefficient that overflows ``dtype`` (loads.nx=1e39 with dtype=float32)
    is a :class:`ConfigError` naming its config key; Model would name only the
    term and its Python argument."""
    try:
        _check_coefficients_fit([term], dtype)
    except ValueError as exc:
        bad = next(c for c in term.coefficient_names
                   if not bool(torch.isfinite(getattr(term, c).detach().to(dtype)).all()))
        raise ConfigError(_config_key(node, path, bad) if bad in node else path, str(exc)) from None


def build_model(cfg, **overrides) -> Model:
    """The :class:`Model` of a scene, built by ``instantiate``: the lattice
    node, each ``cfg.scene_terms`` node (the built-in terms, from the term
    catalogue: bending, springs, non-overlap and the loads), each
    ``cfg.bc.conditions`` node and ``cfg.terms``. A term whose coefficients
    are all zero is left out (a scene computes only what it uses).

    ``overrides`` replace values by symbol: any of
    ``nx ny nz np nrot b_int b_ext k k_diag c1 c2 c3 twist`` (a number or an
    (S,) tensor, for a batch of scenes) reaches every node that interpolates
    its key (``force: ${loads.nx}``); ``lattice`` (a Lattice), ``terms``
    (further EnergyTerm objects), ``dtype`` (a torch dtype).
    """
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    allowed = set(SYMBOL_KEYS) | {"lattice", "terms", "dtype"}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise TypeError(f"build_model got unknown overrides {unknown}; allowed: {sorted(allowed)}")
    lattice = overrides.get("lattice")
    if lattice is None:
        lattice = build_lattice(cfg)
    elif not isinstance(lattice, Lattice):
        raise TypeError(f"lattice must be a torchbundle Lattice, got {type(lattice).__name__}")
    symbols = {k: v for k, v in overrides.items() if k in SYMBOL_KEYS}
    dtype = overrides.get("dtype") or _dtype(cfg)

    terms: list[EnergyTerm] = []
    for name, node in (cfg.get("scene_terms") or {}).items():
        if node is None:  # scene_terms.<name>=null drops a built-in term
            continue
        path = f"scene_terms.{name}"
        term = _instantiate(node, path, **_symbol_kwargs(node, symbols))
        if not isinstance(term, EnergyTerm):
            raise ConfigError(f"{path}._target_", f"{node._target_} made a {type(term).__name__}, not an EnergyTerm")
        _compatible(term, node, path, lattice)
        _fits(term, node, path, dtype)
        terms.append(term)
    terms += extra_terms(cfg)
    terms += list(overrides.get("terms", []) or [])

    bc = cfg.get("bc")
    boundary = []
    pinned = False
    for name, node in ((bc.get("conditions") if bc is not None else None) or {}).items():
        if node is None:
            continue
        cond = _instantiate(node, f"bc.conditions.{name}", **_symbol_kwargs(node, symbols))
        if not isinstance(cond, BoundaryCondition):
            raise ConfigError(f"bc.conditions.{name}._target_",
                              f"{node._target_} made a {type(cond).__name__}, not a BoundaryCondition")
        _fits(cond, node, f"bc.conditions.{name}", dtype)
        pinned = pinned or isinstance(cond, Pinned)
        boundary.append(cond)
    twist = overrides.get("twist", bc.get("twist", 0.0) if bc is not None else 0.0)
    if _nonzero(twist) and not pinned:
        raise ConfigError("bc.twist", "turns the pinned end: it needs a pinned end (bc=clamped_clamped, "
                                      "clamped_pinned or pinned_pinned)")
    scaling = str(_config.plain(cfg.material.get("scaling", "per_length"))) if cfg.get("material") else "per_length"
    return Model(lattice, terms, boundary=boundary, skip_zero=True, dtype=dtype, scaling=scaling)


# -- solving ----------------------------------------------------------------
def _fmt(v) -> str:
    if isinstance(v, torch.Tensor):
        if v.numel() == 1:
            v = v.item()
        else:
            return "[" + ", ".join(f"{x:.6g}" for x in v.flatten().tolist()[:4]) + (", …]" if v.numel() > 4 else "]")
    if isinstance(v, bool):
        return str(v)
    return f"{v:.8g}" if isinstance(v, float) else str(v)


class ProgressLog:
    """A solver ``callback`` that logs iteration, energy, gradient RMS and
    elapsed time every ``every`` iterations or ``seconds`` seconds."""

    def __init__(self, every: int = 1000, seconds: float = 5.0, logger: logging.Logger = log):
        self.every, self.seconds, self.log = max(int(every), 1), float(seconds), logger
        self._last = -math.inf
        self.lines = 0

    def __call__(self, info: IterationInfo) -> None:
        now = time.perf_counter()
        if info.iteration % self.every == 0 or now - self._last >= self.seconds:
            self._last = now
            self.lines += 1
            self.log.info("iter %6d  energy %s  grad_rms %s  evals %d  %.1f s", info.iteration, _fmt(info.energy),
                          _fmt(info.grad_rms), info.evaluations, info.elapsed)


def library_method(method) -> str:
    """The ``method`` :func:`torchbundle.minimize` gets for ``solver.method`` (the same name)."""
    return str(_config.plain(method))


def solve_scene(cfg, model: Model | None = None, q0: torch.Tensor | None = None,
                callback: Callable | None = None) -> Result:
    """Minimise the scene of ``cfg`` from ``model.initial_state(cfg.seed)``
    (or ``q0``, (2, F, n) or (S, 2, F, n)) with ``cfg.solver``'s settings,
    logging progress (or calling ``callback`` instead)."""
    model = build_model(cfg) if model is None else model
    s = cfg.solver
    if q0 is None:
        q0 = model.initial_state(int(cfg.seed), amplitude=float(s.get("amplitude", 0.05)))
    if callback is None:
        callback = ProgressLog(s.get("log_every", 1000), s.get("log_seconds", 5.0))
    method = library_method(s.method)
    shown = method
    if bool(s.get("compile", False)):
        from .. import compiling

        if not compiling.is_compiled(model):
            log.info("compiling the energy (solver.compile=true): %s", "its graph is in this process already"
                     if compiling.in_process(model) else "the first scene of this structure pays the compile "
                     "(about a minute cold, seconds from inductor's disk cache)")
            compiling.compile(model)
        shown = f"{method} (compiled)"
    log.info("solving %s: %s lattice, F=%d, n=%d, terms %s, method %s, gtol %g", cfg.get("name", "scene"),
             model.lattice.kind, model.lattice.num_filaments, model.lattice.n,
             [t.name for t in model.terms], shown, s.gtol)
    return minimize(model, q0, method=method, gtol=float(s.gtol), max_iter=int(s.max_iter),
                    time_limit=None if s.time_limit is None else float(s.time_limit),
                    history_size=int(s.get("history_size", 10)),
                    coordinates=str(_config.plain(s.get("coordinates", "edges"))), callback=callback,
                    certify=bool(s.get("certify", True)), escape=bool(s.get("escape", True)),
                    memory_limit=None if s.get("memory_limit") is None else float(s.memory_limit) * 2 ** 30)


def result_status(result: Result):
    """``(status, stable, min_eigenvalue)`` of a result: ``status`` is
    ``converged``, ``not_converged`` or ``saddle`` (a list for a batch).
    Read from ``result.status``/``.stable``/``.min_eigenvalue`` where the
    solver gives them; else (no certificate) from ``result.converged``, with
    ``stable`` and ``min_eigenvalue`` None."""
    stable = _plain(getattr(result, "stable", None))
    min_eig = _plain(getattr(result, "min_eigenvalue", None))
    status = getattr(result, "status", None)
    if status is None:
        conv = _plain(result.converged)
        to = lambda c: "converged" if c else "not_converged"  # noqa: E731
        status = [to(c) for c in conv] if isinstance(conv, list) else to(conv)
    return status, stable, min_eig


# -- outputs ----------------------------------------------------------------
def config_yaml(cfg) -> str:
    """The run's config as YAML text (interpolations resolved where possible)."""
    try:
        return OmegaConf.to_yaml(cfg, resolve=True)
    except Exception:  # an interpolation into hydra's config outside a Hydra run
        return OmegaConf.to_yaml(cfg)


def config_hash(cfg) -> str:
    """SHA-256 of the config, less the keys that do not change the result."""
    c = OmegaConf.to_container(cfg, resolve=False, throw_on_missing=False)
    for k in _HASH_EXCLUDE:
        c.pop(k, None)
    text = OmegaConf.to_yaml(OmegaConf.create(c), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _plain(v):
    if isinstance(v, torch.Tensor):
        v = v.detach().cpu()
        return v.item() if v.numel() == 1 else v.tolist()
    return v


def summary_record(cfg, model: Model, result: Result, chash: str | None = None) -> dict:
    """The ``summary.json`` record of a solve: energy breakdown, outcome
    (``status``: converged, not_converged or saddle; ``stable``,
    ``min_eigenvalue``: the stability certificate, None when the solver gave
    none), and the main config values (flat enough for
    :mod:`torchbundle.app.collect`). ``chash``: the run's :func:`config_hash`
    (computed here when not given)."""
    status, stable, min_eig = result_status(result)
    def section(name):
        node = cfg.get(name)
        return OmegaConf.to_container(node, resolve=True, throw_on_missing=False) if node is not None else {}

    return {
        "name": cfg.get("name", "scene"),
        "job": cfg.get("job", "solve"),
        "label": None,
        "energy": _plain(result.energy),
        "energies": {k: _plain(v) for k, v in result.energies.items()},
        "status": status,
        "stable": stable,
        "min_eigenvalue": min_eig,
        "converged": _plain(result.converged),
        "grad_rms": _plain(result.grad_rms),
        "iterations": _plain(result.iterations),
        "evaluations": int(result.evaluations),
        "wall_time": float(result.wall_time),
        "peak_memory_gb": None if getattr(result, "peak_memory", None) is None else result.peak_memory / 2 ** 30,
        "message": result.message,
        "method": result.method,
        "stages": list(getattr(result, "stages", []) or []),  # what ran: e.g. lbfgs, newton, certify, escape
        "lattice": {"kind": model.lattice.kind, **section("lattice")},
        "num_filaments": model.lattice.num_filaments,
        "loads": section("loads"),
        "material": section("material"),
        "bc": section("bc"),
        "seed": cfg.get("seed"),
        "dtype": str(_config.plain(cfg.get("dtype", "float64"))),
        "threads": torch.get_num_threads(),
        "measures": {},
        "config_hash": chash if chash is not None else config_hash(cfg),
        "version": __version__,
    }


def write_outputs(outdir, cfg, model: Model, result: Result, extra: dict | None = None,
                  chash: str | None = None) -> dict:
    """Write a solve's files into ``outdir``; ``summary.json`` goes last.

    ``extra`` is merged into the summary record (e.g. ``label``, ``measures``).
    Returns a dict of the paths written (``result``, ``vtm``, ``png``,
    ``summary``).
    """
    return _write_outputs(outdir, cfg, model, result, extra, chash)[0]


def _write_outputs(outdir, cfg, model, result, extra=None, chash=None) -> tuple[dict, dict]:
    """:func:`write_outputs`, returning the paths and the summary record written."""
    from .. import render

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    # The folder is incomplete until the new summary.json lands: an interrupted
    # rewrite must not leave an old summary beside new files (resume would skip it).
    (outdir / "summary.json").unlink(missing_ok=True)
    paths: dict[str, Path] = {}
    paths["result"] = save_solve(outdir / "result.npz", model, result, config_yaml(cfg))
    q = result.q
    from ..analysis import classify  # the behaviour label and the measures behind it (the figure's title)

    cls = classify(model, q)
    if q.ndim == 3:
        r = cfg.get("render")
        if _has_render():
            paths["vtm"] = render.write_vtm(outdir / "bundle.vtm", model, q)
        else:
            log.warning("no bundle.vtm: PyVista is not installed (pip install 'torchbundle[render]')")
        if r is not None and r.enabled:
            paths.update(render.render_views(
                model, q, outdir, field=str(_config.plain(r.field)), hide_stiff_in_end_view=r.hide_stiff_in_end_view,
                cmap=r.cmap, stiff_opacity=r.stiff_opacity, tube_radius=r.tube_radius, size=tuple(r.size),
                name=cfg.get("name"), label=cls.label))
    summary = summary_record(cfg, model, result, chash)
    summary["label"] = cls.labels if cls.batched else cls.label
    summary["alternating"] = cls.alternating if cls.batched else cls.alternating[0]
    summary["measures"] = cls.measures if cls.batched else cls.measures[0]
    if extra:
        summary.update(extra)
    summary["files"] = {k: p.name for k, p in paths.items()}
    paths["summary"] = write_json(outdir / "summary.json", summary)
    return paths, summary


# -- the run ----------------------------------------------------------------
def _has_render() -> bool:
    """Whether the render extra (PyVista) is installed."""
    import importlib.util

    try:
        return importlib.util.find_spec("pyvista") is not None
    except (ImportError, ValueError):
        return False


#: A scene's name is one path component of these characters (it names folders).
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._+=,-@")


def _resume_mode(cfg) -> str:
    v = cfg.get("resume", True)
    if isinstance(v, bool):
        return "converged" if v else "off"
    text = str(v).strip().lower()
    modes = {"true": "converged", "converged": "converged", "false": "off", "off": "off", "all": "all"}
    if text not in modes:
        raise ConfigError("resume", f"must be true (skip converged complete runs), all (skip any complete run) "
                                    f"or false (rerun), got {v!r}")
    return modes[text]


def _positive(s, key, kind=float, allow_none=False, low=0.0, strict=True):
    v = s.get(key)
    if v is None and allow_none:
        return
    ok = is_real(v) and math.isfinite(float(v)) and (float(v) > low if strict else float(v) >= low)
    if kind is int:
        ok = ok and float(v) == int(v)
    if not ok:
        what = {True: "> ", False: ">= "}[strict]
        raise ConfigError(f"solver.{key}", f"must be {'an integer' if kind is int else 'a finite number'} "
                                           f"{what}{low:g}{' or null' if allow_none else ''}, got {v!r}")


def validate(cfg) -> Model | None:
    """Check every value of ``cfg`` that can be checked before a run, and
    raise :class:`ConfigError` (a ValueError naming the key and what is
    allowed) on the first bad one: the name, threads, resume, the solver and
    render settings, and the scene itself (built: every range the library
    checks, named by config key, and compatibility such as a radial pinch on
    a cartesian lattice). Writes nothing. Returns the scene's Model (None for
    an analysis job, whose ``params`` the job checks)."""
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    name = str(cfg.get("name", "scene"))
    if not name or name in (".", "..") or not set(name) <= _NAME_CHARS:
        raise ConfigError("name", f"must be one folder name of letters, digits and . _ + = , - @ "
                                  f"(no / or ..), got {name!r}")
    threads = cfg.get("threads", 1)
    if not is_integer(threads) or threads < 1:
        raise ConfigError("threads", f"must be an integer >= 1, got {threads!r}")
    seed = cfg.get("seed", 0)
    if not is_integer(seed) or not 0 <= seed < 2 ** 64:
        raise ConfigError("seed", f"must be an integer in [0, 2**64) (every run is seeded; -1 does not mean a "
                                  f"random seed), got {seed!r}")
    _resume_mode(cfg)
    job = cfg.get("job", "solve")
    if job != "solve":
        from hydra.utils import get_method

        try:
            get_method(job)
        except Exception as exc:
            raise ConfigError("job", f"cannot import {job!r} ({exc}); give 'solve' or a dotted path "
                                     f"pkg.module.fn to fn(cfg, outdir) -> dict") from None
        return None
    s = cfg.solver
    method = library_method(s.method)
    _positive(s, "gtol")
    _positive(s, "max_iter", int, low=1, strict=False)
    _positive(s, "time_limit", allow_none=True)
    _positive(s, "history_size", int, low=1, strict=False)
    _positive(s, "amplitude", strict=False)
    _positive(s, "log_every", int, low=1, strict=False)
    _positive(s, "log_seconds")
    _positive(s, "memory_limit", allow_none=True, strict=False)
    coords = str(_config.plain(s.get("coordinates", "edges")))
    if coords != "edges" and method != "scipy":
        raise ConfigError("solver.coordinates", f"{coords} is supported by solver.method=scipy only, "
                                                f"got solver.method={_config.plain(s.method)}")
    r = cfg.get("render")
    if r is not None and r.enabled:
        if not _has_render():
            raise ConfigError("render", "renders need PyVista: pip install 'torchbundle[render]' (or render=off)")
        from ..render import check_options

        try:
            check_options(**{k: _config.plain(v) for k, v in
                             OmegaConf.to_container(r, resolve=True).items()})
        except ValueError as exc:
            msg = str(exc)
            key = msg.split(" ", 1)[0]
            raise ConfigError(key, msg.split(" ", 1)[1] if key.startswith("render.") else msg) from None
    return build_model(cfg)


def output_dir(cfg, outdir=None) -> Path:
    """``outdir``, else ``cfg.outdir``, else Hydra's run directory. A
    multirun refuses ``cfg.outdir``: every scene would share the one folder."""
    if outdir is not None:
        return Path(outdir)
    from hydra.core.hydra_config import HydraConfig

    hydra_on = HydraConfig.initialized()
    if cfg.get("outdir"):
        if hydra_on and str(HydraConfig.get().mode) == "RunMode.MULTIRUN":
            raise ConfigError("outdir", "a multirun puts each scene in its own folder under hydra.sweep.dir; "
                                        "outdir would make every scene share one (use hydra.sweep.dir=...)")
        return Path(cfg.outdir)
    if hydra_on:
        return Path(HydraConfig.get().runtime.output_dir)
    raise ValueError("outdir: not inside a Hydra run; pass outdir=... or set the cfg key outdir")


def _complete(outdir: Path, cfg, chash: str, mode: str) -> dict | None:
    import json

    p = outdir / "summary.json"
    if not p.is_file():
        return None
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(s, dict) or s.get("config_hash") != chash:
        log.warning("%s holds a run of a different config: redoing it", outdir)
        return None
    files = s.get("files") or {}
    for name in files.values():
        if not (outdir / name).is_file():
            log.warning("%s: %s, listed in summary.json, is missing: redoing the scene", outdir, name)
            return None
    if "result" in files:
        from ..io import ResultFileError, load_result

        try:
            load_result(outdir / files["result"])
        except (ResultFileError, OSError) as exc:  # every malformed result file is a ResultFileError
            log.warning("%s: redoing the scene: %s", outdir, exc)
            return None
    status = s.get("status", "converged" if s.get("converged", True) else "not_converged")
    statuses = status if isinstance(status, list) else [status]
    if mode == "converged" and s.get("job", "solve") == "solve" and any(x != "converged" for x in statuses):
        log.warning("%s holds a complete run whose status is %s: re-running it (resume=all skips it)",
                    outdir, status)
        return None
    return s


def _status_warning(status, stable, min_eig, result) -> str | None:
    statuses = status if isinstance(status, list) else [status]
    bad = [i for i, x in enumerate(statuses) if x != "converged"]
    if not bad:
        return None
    if not isinstance(status, list):
        if status == "saddle":
            return f"the solve ended at a saddle, not a minimum (lowest Hessian eigenvalue {_fmt(min_eig)})"
        if status == "converged_uncertified":
            return f"the solve converged but is not certified a minimum: {result.message}"
        return f"the solve did not converge: {result.message}"
    return f"{len(bad)} of {len(statuses)} scenes did not end at a converged minimum: " + ", ".join(
        f"scene {i} {statuses[i]}" for i in bad[:8]) + (" ..." if len(bad) > 8 else "")


def run(cfg, outdir=None) -> dict:
    """Run one scene (or ``cfg.job``) and write its outputs; returns the summary.

    Every value is checked (:func:`validate`) before anything is written.
    ``outdir``: the output directory (default ``cfg.outdir``, else Hydra's
    run directory). Temporary files a killed run left in it are removed.
    An unconverged or saddle result still completes (exit status 0): its
    last log line is a WARNING and ``summary.json`` has ``status``
    ``not_converged`` or ``saddle``; ``resume=true`` re-runs it next time.
    """
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    model = validate(cfg)
    out = output_dir(cfg, outdir)
    mode = _resume_mode(cfg)
    chash = config_hash(cfg)  # once a run
    torch.set_num_threads(int(cfg.get("threads", 1)))
    if mode != "off" and out.is_dir():
        done = _complete(out, cfg, chash, mode)
        if done is not None:
            log.info("skipping %s: a complete result is already in %s (resume=false reruns it)",
                     cfg.get("name", "scene"), out)
            done["skipped"] = True
            return done
    with holding(out):  # one live run per folder (FolderInUse names the other)
        removed = remove_stale_temporaries(out)
        if removed:
            log.info("removed %d temporary file(s) a killed run left in %s", len(removed), out)
        if cfg.get("job", "solve") != "solve":
            return _run_job(cfg, out, chash)
        return _solve_and_write(cfg, model, out, chash)


def _run_job(cfg, out: Path, chash: str) -> dict:
    """``cfg.job`` (a dotted path to ``fn(cfg, outdir) -> dict``) and its summary."""
    from hydra.utils import get_method

    job = cfg.job
    fn = get_method(job)
    t0 = time.perf_counter()
    (out / "summary.json").unlink(missing_ok=True)  # any summary.json after the job is the job's own
    record = fn(cfg, out)
    if not isinstance(record, dict):
        raise TypeError(f"job {job} must return a dict, got {type(record).__name__}")
    summary = out / "summary.json"
    if summary.is_file():  # the job wrote its own (e.g. by write_outputs): keep it, add the returned values
        import json

        try:
            record = {**json.loads(summary.read_text()), **record}
        except ValueError:
            pass
    record = dict(record)
    record.setdefault("name", cfg.get("name", "scene"))
    record.setdefault("job", job)
    record.setdefault("wall_time", time.perf_counter() - t0)
    record["config_hash"] = chash
    write_json(summary, record)
    log.info("job %s done in %.1f s; summary %s", job, record["wall_time"], summary)
    return record


def _solve_and_write(cfg, model: Model, out: Path, chash: str) -> dict:
    render_cfg = cfg.get("render")
    if render_cfg is not None and render_cfg.enabled:
        from ..render import offscreen_backend

        offscreen_backend()  # fail before the solve, not after it, without off-screen OpenGL
    result = solve_scene(cfg, model)
    paths, summary = _write_outputs(out, cfg, model, result, chash=chash)
    breakdown = ", ".join(f"{k} {_fmt(v)}" for k, v in result.energies.items())
    files = ", ".join(f"{k} {p}" for k, p in paths.items() if k != "summary")
    label = f"; label {summary['label']}" if summary.get("label") is not None else ""
    log.info("done: energy %s (%s); status %s after %s iterations (%s), %.1f s%s; files: %s; summary %s",
             _fmt(result.energy), breakdown, summary["status"], _fmt(result.iterations), result.message,
             result.wall_time, label, files, paths["summary"])
    warning = _status_warning(summary["status"], summary["stable"], summary["min_eigenvalue"], result)
    if warning:
        log.warning("%s: %s (status %s in %s)", cfg.get("name", "scene"), warning, summary["status"],
                    paths["summary"])
    return summary
