"""The command line: ``python -m torchbundle`` (Hydra) calls :func:`run`.

:func:`run` is a plain function of a composed config, so tests and other
code call it too. The helpers :func:`build_lattice`, :func:`build_model`,
:func:`solve_scene` and :func:`write_outputs` are the pieces analysis jobs
(``job=pkg.module.fn``) reuse.

Every run writes, in its output directory: ``result.npz`` (q, nodes,
energies, config, version; :func:`torchbundle.load_result` reads it),
``bundle.vtm`` (ParaView), ``bundle.png`` (the figure, unless
``render=off``), and last ``summary.json``, whose presence marks a complete
run (``resume=true`` skips such a scene).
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
from .._version import __version__
from ..boundary import Clamped, ClampedJoint, Pinned
from ..energy import AxialLoad, Bending, EnergyTerm, NonOverlap, PinchLoad, RadialPinchLoad, RotationLoad, Springs
from ..io import save_solve, write_json
from ..lattice import AxisymmetricLattice, CartesianLattice, HexagonalLattice, Lattice, TriangulatedLattice
from ..model import Model
from . import config as _config

log = logging.getLogger("torchbundle")

#: The packaged configs (``torchbundle/conf``).
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"

#: Load and material symbols that :func:`build_model` takes as overrides.
LOAD_KEYS = ("nx", "ny", "nz", "np", "nrot")
MATERIAL_KEYS = ("b_int", "b_ext", "k", "k_diag", "c1", "c2", "c3")
#: Keys that do not change a scene's result (left out of its config hash).
_HASH_EXCLUDE = ("resume", "threads", "outdir")


# -- building ---------------------------------------------------------------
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

    Rows are ``y, z`` or ``y, z, stiff`` (0/1); a header line and ``#``
    comments are skipped.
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
            continue  # header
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


def build_lattice(cfg) -> Lattice:
    """The lattice of ``cfg.lattice`` (or of a lattice node itself)."""
    lat = _lattice_node(cfg)
    kind = lat.kind
    if kind == "cartesian":
        return CartesianLattice(lat.l, lat.m, lat.n, lat.length, width=lat.width, height=lat.height)
    if kind == "axisymmetric":
        return AxisymmetricLattice(lat.l, lat.m, lat.n, lat.length, radius=lat.radius)
    if kind == "triangulated":
        if lat.get("points_file") is None or OmegaConf.is_missing(lat, "points_file"):
            raise ValueError("lattice.points_file: a triangulated lattice needs a CSV of (y, z) points "
                             "(lattice.points_file=path/to/points.csv)")
        pts, stiff = read_points(lat.points_file)
        return TriangulatedLattice(pts, lat.n, lat.length, stiff=stiff)
    if kind == "hexagonal":
        return HexagonalLattice(lat.rings, lat.n, lat.length, spacing=lat.spacing)
    raise ValueError(f"lattice.kind must be one of {_config.LATTICE_KINDS}, got {kind!r}")


def _dtype(cfg) -> torch.dtype:
    name = cfg.get("dtype", "float64")
    if name not in _config.DTYPES:
        raise ValueError(f"dtype must be one of {_config.DTYPES}, got {name!r}")
    return getattr(torch, name)


def _nonzero(v) -> bool:
    if isinstance(v, torch.Tensor):
        return bool((v != 0).any())
    return v is not None and float(v) != 0.0


def extra_terms(cfg) -> list[EnergyTerm]:
    """Instantiate ``cfg.terms`` (``_target_`` nodes) as energy terms."""
    from hydra.utils import instantiate

    out = []
    for i, node in enumerate(cfg.get("terms", []) or []):
        if not (isinstance(node, DictConfig) and "_target_" in node):
            raise ValueError(f"terms[{i}] must be a mapping with a _target_ (e.g. "
                             f"{{_target_: mypackage.MyTerm, coef: 1.0}}), got {node!r}")
        term = instantiate(node)
        if not isinstance(term, EnergyTerm):
            raise TypeError(f"terms[{i}]: {node._target_} made a {type(term).__name__}, not an EnergyTerm")
        out.append(term)
    return out


def build_model(cfg, **overrides) -> Model:
    """The :class:`Model` of a scene. Only terms with a non-zero coefficient
    are assembled (a scene computes only what it uses):

    ======================  ===================================================
    Bending(b_int, b_ext)   Springs(k, k_diag), NonOverlap(c1, c2, signed)
    AxialLoad(nx)           PinchLoad(ny, nz) (cartesian only)
    RadialPinchLoad(np)     (axisymmetric and triangulated) RotationLoad(nrot)
    bc.kind                 clamped -> Clamped(c3) (or ClampedJoint with
                            bc.clamp=joint), pinned -> Pinned(c3, bc.twist),
                            clamped_pinned -> both
    ======================  ===================================================

    plus ``cfg.terms``. ``overrides`` replace values by symbol: any of
    ``nx ny nz np nrot b_int b_ext k k_diag c1 c2 c3 twist`` (a number or an
    (S,) tensor, for a batch of scenes), ``lattice`` (a Lattice), ``terms``
    (further EnergyTerm objects), ``dtype`` (a torch dtype).
    """
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    allowed = set(LOAD_KEYS) | set(MATERIAL_KEYS) | {"twist", "lattice", "terms", "dtype"}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise TypeError(f"build_model got unknown overrides {unknown}; allowed: {sorted(allowed)}")
    lattice = overrides.get("lattice")
    if lattice is None:
        lattice = build_lattice(cfg)
    elif not isinstance(lattice, Lattice):
        raise TypeError(f"lattice must be a torchbundle Lattice, got {type(lattice).__name__}")
    mat = {k: overrides.get(k, cfg.material.get(k)) for k in MATERIAL_KEYS}
    loads = {k: overrides.get(k, cfg.loads.get(k)) for k in LOAD_KEYS}
    twist = overrides.get("twist", cfg.bc.get("twist", 0.0))

    terms: list[EnergyTerm] = [
        Bending(b_int=mat["b_int"], b_ext=mat["b_ext"]),
        Springs(k=mat["k"], k_diag=mat["k_diag"]),
        NonOverlap(c1=mat["c1"], c2=mat["c2"], signed=bool(cfg.material.get("signed", True))),
    ]
    if _nonzero(loads["nx"]):
        terms.append(AxialLoad(loads["nx"]))
    if _nonzero(loads["ny"]) or _nonzero(loads["nz"]):
        if lattice.kind != "cartesian":
            raise ValueError(f"loads.ny/loads.nz (pinch) act on the faces of a cartesian lattice, not a "
                             f"{lattice.kind} one; use loads.np (radial pinch) instead")
        terms.append(PinchLoad(loads["ny"], loads["nz"]))
    if _nonzero(loads["np"]):
        if lattice.kind == "cartesian":
            raise ValueError("loads.np (radial pinch) needs a round boundary (axisymmetric or triangulated "
                             "lattice); use loads.ny/loads.nz on a cartesian lattice")
        terms.append(RadialPinchLoad(loads["np"]))
    if _nonzero(loads["nrot"]):
        terms.append(RotationLoad(loads["nrot"]))
    terms += extra_terms(cfg)
    terms += list(overrides.get("terms", []) or [])

    kind, clamp = cfg.bc.kind, cfg.bc.get("clamp", "penalty")
    if kind not in _config.BC_KINDS:
        raise ValueError(f"bc.kind must be one of {_config.BC_KINDS}, got {kind!r}")
    if clamp not in _config.CLAMPS:
        raise ValueError(f"bc.clamp must be one of {_config.CLAMPS}, got {clamp!r}")
    boundary = []
    if kind in ("clamped", "clamped_pinned"):
        boundary.append(Clamped(mat["c3"]) if clamp == "penalty" else ClampedJoint())
    if kind in ("pinned", "clamped_pinned"):
        boundary.append(Pinned(mat["c3"], twist=twist))
    dtype = overrides.get("dtype") or _dtype(cfg)
    return Model(lattice, terms, boundary=boundary, skip_zero=True, dtype=dtype)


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
    log.info("solving %s: %s lattice, F=%d, n=%d, terms %s, method %s, gtol %g", cfg.get("name", "scene"),
             model.lattice.kind, model.lattice.num_filaments, model.lattice.n,
             [t.name for t in model.terms], s.method, s.gtol)
    return minimize(model, q0, method=s.method, gtol=float(s.gtol), max_iter=int(s.max_iter),
                    time_limit=None if s.time_limit is None else float(s.time_limit),
                    history_size=int(s.get("history_size", 10)), coordinates=str(s.get("coordinates", "edges")),
                    callback=callback)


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


def summary_record(cfg, model: Model, result: Result) -> dict:
    """The ``summary.json`` record of a solve: energy breakdown, outcome, and
    the main config values (flat enough for :mod:`torchbundle.collect`)."""
    def section(name):
        node = cfg.get(name)
        return OmegaConf.to_container(node, resolve=True, throw_on_missing=False) if node is not None else {}

    return {
        "name": cfg.get("name", "scene"),
        "job": cfg.get("job", "solve"),
        "label": None,
        "energy": _plain(result.energy),
        "energies": {k: _plain(v) for k, v in result.energies.items()},
        "converged": _plain(result.converged),
        "grad_rms": _plain(result.grad_rms),
        "iterations": _plain(result.iterations),
        "evaluations": int(result.evaluations),
        "wall_time": float(result.wall_time),
        "message": result.message,
        "method": result.method,
        "lattice": section("lattice"),
        "num_filaments": model.lattice.num_filaments,
        "loads": section("loads"),
        "material": section("material"),
        "bc": section("bc"),
        "seed": cfg.get("seed"),
        "dtype": cfg.get("dtype", "float64"),
        "threads": torch.get_num_threads(),
        "measures": {},
        "config_hash": config_hash(cfg),
        "version": __version__,
    }


def write_outputs(outdir, cfg, model: Model, result: Result, extra: dict | None = None) -> dict:
    """Write a solve's files into ``outdir``; ``summary.json`` goes last.

    ``extra`` is merged into the summary record (e.g. ``label``, ``measures``).
    Returns a dict of the paths written (``result``, ``vtm``, ``png``,
    ``summary``).
    """
    from .. import render

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    # The folder is incomplete until the new summary.json lands: an interrupted
    # rewrite must not leave an old summary beside new files (resume would skip it).
    (outdir / "summary.json").unlink(missing_ok=True)
    paths: dict[str, Path] = {}
    paths["result"] = save_solve(outdir / "result.npz", model, result, config_yaml(cfg))
    q = result.q
    if q.ndim == 3:
        paths["vtm"] = render.write_vtm(outdir / "bundle.vtm", model, q)
    from ..analysis import classify  # the behaviour label and the measures behind it

    cls = classify(model, q)
    if q.ndim == 3:
        r = cfg.get("render")
        if r is not None and r.enabled:
            paths.update(render.render_views(
                model, q, outdir, field=r.field, hide_stiff_in_end_view=r.hide_stiff_in_end_view, cmap=r.cmap,
                stiff_opacity=r.stiff_opacity, tube_radius=r.tube_radius, size=tuple(r.size),
                name=cfg.get("name"), label=cls.label))
    summary = summary_record(cfg, model, result)
    summary["label"] = cls.labels if cls.batched else cls.label
    summary["alternating"] = cls.alternating if cls.batched else cls.alternating[0]
    summary["measures"] = cls.measures if cls.batched else cls.measures[0]
    if extra:
        summary.update(extra)
    summary["files"] = {k: p.name for k, p in paths.items()}
    paths["summary"] = write_json(outdir / "summary.json", summary)
    return paths


# -- the run ----------------------------------------------------------------
def output_dir(cfg, outdir=None) -> Path:
    """``outdir``, else ``cfg.outdir``, else Hydra's run directory."""
    if outdir is not None:
        return Path(outdir)
    if cfg.get("outdir"):
        return Path(cfg.outdir)
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    raise ValueError("outdir: not inside a Hydra run; pass outdir=... or set the cfg key outdir")


def _complete(outdir: Path, cfg) -> dict | None:
    import json

    p = outdir / "summary.json"
    if not p.is_file():
        return None
    try:
        s = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if s.get("config_hash") != config_hash(cfg):
        log.warning("%s holds a run of a different config: redoing it", outdir)
        return None
    files = s.get("files") or {}
    for name in files.values():
        if not (outdir / name).is_file():
            log.warning("%s: %s, listed in summary.json, is missing: redoing the scene", outdir, name)
            return None
    if "result" in files:
        from ..io import load_result

        try:
            load_result(outdir / files["result"])
        except ValueError as exc:
            log.warning("%s: redoing the scene: %s", outdir, exc)
            return None
    return s


def run(cfg, outdir=None) -> dict:
    """Run one scene (or ``cfg.job``) and write its outputs; returns the summary.

    ``outdir``: the output directory (default ``cfg.outdir``, else Hydra's
    run directory).
    """
    if not isinstance(cfg, DictConfig):
        raise TypeError(f"cfg must be an OmegaConf DictConfig, got {type(cfg).__name__}")
    threads = int(cfg.get("threads", 1))
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    out = output_dir(cfg, outdir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.get("resume", True):
        done = _complete(out, cfg)
        if done is not None:
            log.info("skipping %s: a complete result is already in %s (resume=false reruns it)",
                     cfg.get("name", "scene"), out)
            done["skipped"] = True
            return done

    job = cfg.get("job", "solve")
    if job != "solve":
        from hydra.utils import get_method

        try:
            fn = get_method(job)
        except Exception as exc:
            raise ValueError(f"job: cannot import {job!r} ({exc}); give 'solve' or a dotted path "
                             f"pkg.module.fn to fn(cfg, outdir) -> dict") from None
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
        record["config_hash"] = config_hash(cfg)
        write_json(summary, record)
        log.info("job %s done in %.1f s; summary %s", job, record["wall_time"], summary)
        return record

    render_cfg = cfg.get("render")
    if render_cfg is not None and render_cfg.enabled:
        from ..render import check_options, offscreen_backend

        # Fail before the solve, not after it, on a bad option or no off-screen OpenGL.
        check_options(**OmegaConf.to_container(render_cfg, resolve=True))
        offscreen_backend()
    model = build_model(cfg)
    result = solve_scene(cfg, model)
    paths = write_outputs(out, cfg, model, result)
    breakdown = ", ".join(f"{k} {_fmt(v)}" for k, v in result.energies.items())
    files = ", ".join(f"{k} {p}" for k, p in paths.items() if k != "summary")
    import json

    summary = json.loads(paths["summary"].read_text())
    label = f"; label {summary['label']}" if summary.get("label") is not None else ""
    log.info("done: energy %s (%s); converged %s after %s iterations (%s), %.1f s%s; files: %s; summary %s",
             _fmt(result.energy), breakdown, _fmt(result.converged), _fmt(result.iterations), result.message,
             result.wall_time, label, files, paths["summary"])
    return summary
