"""Analysis jobs for the command line: ``job=torchbundle.app.jobs.<name>``.

Each is ``fn(cfg, outdir: pathlib.Path) -> dict`` (the CLI contract of
:func:`torchbundle.app.cli.run`), reads its free-form parameters from
``cfg.params``, writes a results JSON and its figures into ``outdir``, and
returns the record that becomes ``summary.json``. The experiments
``conf/experiment/analysis/*.yaml`` set the defaults, sized to run in a few
minutes on one thread.
"""
from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

from ..defaults import GTOL
from ..io import atomic_write

log = logging.getLogger("torchbundle")


def _params(cfg, defaults: dict) -> dict:
    from omegaconf import OmegaConf

    given = cfg.get("params") or {}
    given = OmegaConf.to_container(given, resolve=True) if not isinstance(given, dict) else dict(given)
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        raise ValueError(f"params: unknown key(s) {unknown} for this job; it takes {sorted(defaults)}")
    return {**defaults, **given}


def _write(outdir: Path, name: str, record: dict) -> Path:
    """A results JSON, written atomically (a killed job leaves the old file or none)."""
    path = Path(outdir) / name
    text = json.dumps(record, indent=2, default=float)
    with atomic_write(path, "w") as f:
        f.write(text)
    return path


def _order(ns, err) -> float:
    """Convergence order: minus the least-squares slope of log|err| against log n."""
    return float(-np.polyfit(np.log(np.asarray(ns, float)), np.log(np.abs(np.asarray(err, float))), 1)[0])


# -- Euler validation ---------------------------------------------------------
def elastica_shortening(load_ratio: float) -> float:
    """End shortening ``Δ/L`` of the pinned-pinned elastica at ``P/P_cr``:
    ``P/P_cr = (2K(m)/π)²`` and ``Δ/L = 2(1 - E(m)/K(m))`` with ``m = k² = sin²(α/2)``
    (complete elliptic integrals; 0 for ``P <= P_cr``)."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    if load_ratio <= 1:
        return 0.0
    m = brentq(lambda m: (2 * ellipk(m) / math.pi) ** 2 - load_ratio, 0.0, 1 - 1e-15)
    return float(2 * (1 - ellipe(m) / ellipk(m)))


def column_builder(n: int, bc: str, B: float = 1.0, L: float = 1.0, c3: float = 1e7):
    """``load -> Model`` of one filament (``CartesianLattice(1, 1, n, L)``,
    ``Bending(B, B)``, ``AxialLoad(load)``) with end conditions ``bc``:
    ``pinned`` (Pinned), ``joint`` (ClampedJoint + Pinned) or ``clamp``
    (the thesis's Clamped + Pinned), penalties ``c3``."""
    import torchbundle as tb

    if bc not in ("pinned", "joint", "clamp"):
        raise ValueError(f"bc must be 'pinned', 'joint' or 'clamp', got {bc!r}")

    def build(P):
        bnd = {"pinned": [tb.Pinned(c3)], "joint": [tb.ClampedJoint(), tb.Pinned(c3)],
               "clamp": [tb.Clamped(c3), tb.Pinned(c3)]}[bc]
        return tb.Model(tb.CartesianLattice(1, 1, n, L), [tb.Bending(B, B), tb.AxialLoad(P)], bnd)

    return build


def euler_validation(cfg, outdir: Path) -> dict:
    """Critical loads of a single filament against Euler's, their convergence
    in n, the effect of the penalty ``c3``, and a load path across the
    pinned Euler load.

    params: ``ns`` (resolutions), ``B``, ``L``, ``c3``, ``c3_study`` (penalties
    tried at ``n_c3``), ``path_n``, ``path_fractions`` (loads of the path as
    fractions of ``π²B/L²``), ``rtol``.

    Exact answers: pinned ``π²B/L²``; ClampedJoint + pinned ``4π²B/L²``; the
    thesis's Clamped + pinned ``4π²B/(L-r)²`` (docs/model.md §4), so ``4π²B/L²``
    only as O(1/n).
    """
    from .. import stability
    from ..continuation import continuation
    from ..analysis import plots

    p = _params(cfg, {"ns": [8, 16, 32, 64, 128], "B": 1.0, "L": 1.0, "c3": 1e7,
                      "c3_study": [1.0, 10.0, 100.0, 1e3, 1e4, 1e6, 1e8, 1e10], "n_c3": 64, "path_n": 32,
                      "path_fractions": [0.6, 0.8, 0.9, 0.95, 1.02, 1.05, 1.1, 1.2, 1.3, 1.4], "rtol": 1e-9})
    outdir = Path(outdir)
    B, L = float(p["B"]), float(p["L"])
    exact = {"pinned": math.pi ** 2 * B / L ** 2, "joint": 4 * math.pi ** 2 * B / L ** 2,
             "clamp": 4 * math.pi ** 2 * B / L ** 2}
    names = {"pinned": "pinned", "joint": "ClampedJoint + pinned", "clamp": "thesis Clamped + pinned"}
    ns = [int(n) for n in p["ns"]]
    table = {}
    for bc in exact:
        rows = []
        for n in ns:
            build = column_builder(n, bc, B, L, float(p["c3"]))
            pc = stability.critical_load(build, 0.3 * exact[bc], 2.0 * exact[bc], rtol=float(p["rtol"]))
            lam0 = stability.lowest_eigenvalue(build(0.0))
            row = {"n": n, "critical_load": pc, "rel_error": (pc - exact[bc]) / exact[bc],
                   "lambda0_over_r": lam0 / (L / n)}
            if bc == "clamp":
                ref = 4 * math.pi ** 2 * B / (L - L / n) ** 2
                row["rel_error_vs_L_minus_r"] = (pc - ref) / ref
            rows.append(row)
        table[bc] = rows
    orders = {bc: _order(ns, [r["rel_error"] for r in rows]) for bc, rows in table.items()}
    orders["clamp_vs_L_minus_r"] = _order(ns, [r["rel_error_vs_L_minus_r"] for r in table["clamp"]])
    # penalty size: pinned, and the thesis's clamp (its stiffness matters for the clamp)
    c3_rows = []
    for c3 in p["c3_study"]:
        row = {"c3": float(c3)}
        for bc in ("pinned", "clamp"):
            build = column_builder(int(p["n_c3"]), bc, B, L, float(c3))
            try:
                pc = stability.critical_load(build, 0.05 * exact[bc], 2.0 * exact[bc], rtol=float(p["rtol"]))
                row[bc] = (pc - exact[bc]) / exact[bc]
            except ValueError:
                row[bc] = None  # no sign change in the bracket
        c3_rows.append(row)
    # the path across the pinned Euler load
    n = int(p["path_n"])
    build = column_builder(n, "pinned", B, L, 1e5)
    pcr_n = stability.critical_load(build, 0.3 * exact["pinned"], 2.0 * exact["pinned"], rtol=float(p["rtol"]))
    loads = [f * exact["pinned"] for f in p["path_fractions"]]
    t0 = time.perf_counter()
    path = continuation(build, loads, build(0.0).reference_state(), eigs=3, down=True, gtol=1e-7)
    path_time = time.perf_counter() - t0
    figs = {
        "convergence": plots.convergence(outdir / "euler_convergence.png", ns,
                                         {names[bc]: [r["rel_error"] for r in table[bc]] for bc in table},
                                         title="single filament: critical load against Euler's"),
        "load_response": plots.load_response(
            outdir / "euler_load_response.png", path.loads("up"), path.series("end_shortening_mean"),
            path.series("max_deflection"),
            down=(path.loads("down"), path.series("end_shortening_mean", "down"),
                  path.series("max_deflection", "down")),
            critical=pcr_n, title=f"pinned filament, n = {n}: continuation up and down"),
        "eigenvalues": plots.eigenvalues_vs_load(
            outdir / "euler_eigenvalues.png", path.loads("up"), [s.eigenvalues for s in path.up], critical=pcr_n,
            title="lowest eigenvalues along the path (straight, then buckled)"),
    }
    # the pinned elastica: P/P_cr = (2K(k)/π)², end shortening 2(1 - E(k)/K(k))
    elastica = [{"load_ratio": s.load / pcr_n, "end_shortening": s.measures["end_shortening_mean"],
                 "elastica": elastica_shortening(s.load / pcr_n)} for s in path.up]
    record = {"exact": exact, "table": table, "orders": orders, "c3_study": c3_rows,
              "path": {"n": n, "critical_load": pcr_n, "wall_time": path_time, "snaps": path.snaps,
                       "hysteresis": path.hysteresis, "labels": [s.label for s in path.up],
                       "elastica": elastica, "eigenvalues": [s.eigenvalues for s in path.up]},
              "figures": {k: v.name for k, v in figs.items()}}
    _write(outdir, "euler_validation.json", record)
    n64 = {bc: next((r["rel_error"] for r in rows if r["n"] == 64), None) for bc, rows in table.items()}
    return {"orders": orders, "rel_error_n64": n64, "label": "validation", "measures": {"orders": orders},
            "files": {"results": "euler_validation.json", **{k: v.name for k, v in figs.items()}}}


# -- breakthrough under N_p = 0.2 -----------------------------------------------
def breakthrough_np02(cfg, outdir: Path) -> dict:
    """Breakthrough load under a radial pinch by seed consistency (thesis 8.2.2).

    For each axial load in ``params.loads`` the scene of ``cfg`` (lattice,
    material, bc) with ``np = params.np`` is solved from ``len(params.seeds)``
    random states in one batched solve; the fraction labelled
    ``breakthrough`` is recorded and the critical load is the lowest load
    whose fraction reaches ``params.level``. With ``params.path``, a
    continuation from seed 0 along the same loads is added (and, with
    ``params.animate``, a GIF of it).

    params: ``n`` (overrides lattice.n to keep it affordable), ``np``,
    ``loads``, ``seeds``, ``level``, ``gtol``, ``max_iter``, ``time_limit``
    (seconds per batched solve), ``path``, ``animate``.
    """
    from omegaconf import OmegaConf

    from . import cli
    from ..continuation import continuation, seed_consistency
    from ..lattice import AxisymmetricLattice
    from ..analysis import plots

    p = _params(cfg, {"n": None, "np": 0.2, "loads": [0.5, 0.55, 0.6, 0.65, 0.7, 0.8],
                      "seeds": [0, 1, 2, 3, 4, 5], "level": 0.5, "gtol": GTOL, "max_iter": 3000,
                      "time_limit": 45.0, "path": True, "animate": True})
    outdir = Path(outdir)
    lat_cfg = OmegaConf.to_container(cfg.lattice, resolve=True)
    n = int(p["n"]) if p["n"] else int(lat_cfg["n"])
    lattice = cli.build_lattice(OmegaConf.create({**lat_cfg, "n": n}))
    if not isinstance(lattice, AxisymmetricLattice):
        raise ValueError(f"lattice.kind must be axisymmetric for this job, got {lattice.kind}")

    def build(load):
        return cli.build_model(cfg, nx=load, np=float(p["np"]), lattice=lattice)

    t0 = time.perf_counter()
    cons = seed_consistency(build, p["loads"], p["seeds"], label="breakthrough", level=float(p["level"]),
                            gtol=float(p["gtol"]), max_iter=int(p["max_iter"]),
                            time_limit=None if p["time_limit"] is None else float(p["time_limit"]),
                            callback=lambda load, f, lab: log.info("N_x %.4g: breakthrough fraction %.2f %s",
                                                                   load, f, lab))
    figs = {"consistency": plots.consistency(outdir / "breakthrough_consistency.png", cons.loads, cons.fractions,
                                             level=cons.level, critical=cons.critical,
                                             title=f"axisymmetric {lattice.l}x{lattice.m}, n={n}, "
                                                   f"$N_p$={p['np']}: {len(cons.seeds)} seeds a load")}
    record = {"params": p, "consistency": cons.to_dict(), "critical_load": cons.critical,
              "thesis_range": [0.61, 0.64]}
    if p["path"]:
        q0 = build(float(p["loads"][0])).initial_state(int(p["seeds"][0]))
        path = continuation(build, p["loads"], q0, eigs=0, gtol=float(p["gtol"]), max_iter=int(p["max_iter"]),
                            time_limit=None if p["time_limit"] is None else float(p["time_limit"]))
        record["path"] = {"loads": list(path.loads("up")), "labels": [s.label for s in path.up],
                          "converged": [s.converged for s in path.up], "snaps": path.snaps,
                          "end_shortening": list(path.series("end_shortening_mean")),
                          "pinch_depth": list(path.series("pinch_depth_max"))}
        figs["load_response"] = plots.load_response(
            outdir / "breakthrough_load_response.png", path.loads("up"), path.series("end_shortening_mean"),
            path.series("max_deflection"), critical=cons.critical,
            title=f"continuation from seed {p['seeds'][0]}, $N_p$={p['np']}")
        if p["animate"]:
            figs["animation"] = plots.animate_path(outdir / "breakthrough_path.gif", build, path.up)
    record["wall_time"] = time.perf_counter() - t0
    record["figures"] = {k: v.name for k, v in figs.items()}
    _write(outdir, "breakthrough_np02.json", record)
    return {"critical_load": cons.critical, "fractions": cons.fractions, "loads": cons.loads,
            "label": "breakthrough" if cons.critical is not None else "no_breakthrough",
            "measures": {"fractions": cons.fractions, "critical_load": cons.critical},
            "files": {"results": "breakthrough_np02.json", **{k: v.name for k, v in figs.items()}}}


# -- phase diagram --------------------------------------------------------------
def phase_diagram_asm(cfg, outdir: Path) -> dict:
    """Labels over a grid of (N_x, N_p) on the scene of ``cfg``, all scenes
    in one batched solve with per-scene load coefficients.

    params: ``n`` (overrides lattice.n), ``nx``, ``np`` (the grid), ``seed``,
    ``gtol``, ``max_iter``, ``time_limit`` (seconds for the whole batch).
    """
    from omegaconf import OmegaConf

    from . import cli
    from .. import minimize
    from ..analysis import plots
    from ..analysis.classify import classify

    p = _params(cfg, {"n": None, "nx": [0.0, 0.2, 0.4, 0.6, 0.8], "np": [0.0, 0.1, 0.2], "seed": 0, "gtol": GTOL,
                      "max_iter": 3000, "time_limit": 240.0})
    outdir = Path(outdir)
    lat_cfg = OmegaConf.to_container(cfg.lattice, resolve=True)
    n = int(p["n"]) if p["n"] else int(lat_cfg["n"])
    lattice = cli.build_lattice(OmegaConf.create({**lat_cfg, "n": n}))
    nx = [float(v) for v in p["nx"]]
    npv = [float(v) for v in p["np"]]
    gx, gp = np.meshgrid(nx, npv)  # (len(np), len(nx))
    NX = torch.tensor(gx.ravel(), dtype=torch.float64)
    NP = torch.tensor(gp.ravel(), dtype=torch.float64)
    model = cli.build_model(cfg, nx=NX, np=NP, lattice=lattice)
    S = NX.numel()
    q0 = model.initial_state([int(p["seed"])] * S)
    t0 = time.perf_counter()
    res = minimize(model, q0, method="batched", gtol=float(p["gtol"]), max_iter=int(p["max_iter"]),
                   time_limit=None if p["time_limit"] is None else float(p["time_limit"]), on_nonfinite="return")
    wall = time.perf_counter() - t0
    cls = classify(model, res.q)
    shape = gx.shape
    labels = [cls.labels[i * shape[1]:(i + 1) * shape[1]] for i in range(shape[0])]
    conv = res.converged.reshape(shape).tolist()
    folded = [[m["folded_fraction"] > 0.5 for m in cls.measures[i * shape[1]:(i + 1) * shape[1]]]
              for i in range(shape[0])]
    fig = plots.phase_diagram(outdir / "phase_diagram_asm.png", nx, npv, labels, converged=conv, folded=folded,
                              title=f"axisymmetric {lattice.l}x{lattice.m}, n={n}: labels (hollow: not converged)")
    record = {"params": p, "nx": nx, "np": npv, "labels": labels, "converged": conv,
              "grad_rms": res.grad_rms.reshape(shape).tolist(), "alternating": cls.alternating,
              "measures": cls.measures, "wall_time": wall, "figures": {"phase_diagram": fig.name}}
    _write(outdir, "phase_diagram_asm.json", record)
    return {"labels": labels, "converged": conv, "wall_time": wall, "label": "phase_diagram",
            "measures": {"labels": labels}, "files": {"results": "phase_diagram_asm.json", "phase_diagram": fig.name}}


__all__ = ["elastica_shortening", "column_builder", "euler_validation", "breakthrough_np02", "phase_diagram_asm"]


# -- twist sweep ----------------------------------------------------------------
def twist_sweep(cfg, outdir: Path) -> dict:
    """Command-line job ``job=torchbundle.app.jobs.twist_sweep``.

    Builds the scene of ``cfg`` (it must have a pinned end), sweeps the twist
    through ``params.angles`` (or ``linspace(0, params.max_twist,
    params.steps)``) by continuation from ``model.initial_state(cfg.seed)``,
    with ``cfg.solver``'s settings, and writes to ``outdir``:
    ``twist_sweep.npz`` (the arrays of :func:`sweep`), ``torque.png`` and,
    when ``cfg.render.enabled``, side/end renders at the angles of
    ``params.render_at`` (the nearest swept ones). Returns the summary record.
    """
    from ..twist import _angles, plot_torque, set_twist, sweep, torque
    from . import cli
    from .cli import build_model

    outdir = Path(outdir)
    params = cfg.get("params") or {}
    angles = _angles(params)
    model = build_model(cfg, twist=angles[0])
    s = cfg.solver
    q0 = model.initial_state(int(cfg.seed), amplitude=float(s.get("amplitude", 0.05)))
    def report(i, a, res):
        log.info("twist %.4f: energy %.8g torque %.6g converged %s after %d iterations (%.1f s)", a,
                 float(res.energy), float(torque(model, res.q)), bool(res.converged), int(res.iterations),
                 res.wall_time)

    data = sweep(model, angles, q0, method=cli.library_method(s.method), gtol=float(s.gtol), max_iter=int(s.max_iter),
                 time_limit=None if s.get("time_limit") is None else float(s.time_limit), callback=report)
    npz = outdir / "twist_sweep.npz"
    with atomic_write(npz, "wb") as f:
        np.savez(f, **{k: v for k, v in data.items() if k != "energies"},
                 **{f"energy_{k}": v for k, v in data["energies"].items()})
    files = {"sweep": npz.name}
    lat = model.lattice
    title = f"{lat.kind} {getattr(lat, 'l', '')}×{getattr(lat, 'm', '')}, n={lat.n}, L={lat.length:g}"
    files["torque_png"] = plot_torque(outdir / "torque.png", data, title).name
    if cfg.render.get("enabled", False):
        from ..render import render_views

        for want in params.get("render_at", []) or []:
            i = int(np.argmin(np.abs(data["angle"] - float(want))))
            a = float(data["angle"][i])
            set_twist(model, a)
            paths = render_views(model, torch.as_tensor(data["q"][i], dtype=model.dtype), outdir,
                                 field=str(cli._config.plain(cfg.render.field)), prefix=f"twist_{a:.2f}_",
                                 hide_stiff_in_end_view=bool(cfg.render.hide_stiff_in_end_view))
            files.update({f"{k}_{a:.2f}": p.name for k, p in paths.items()})
    return {
        "name": cfg.get("name", "twist_sweep"),
        "angles": data["angle"].tolist(),
        "torque": data["torque"].tolist(),
        "energy": data["energy"].tolist(),
        "converged": data["converged"].tolist(),
        "iterations": data["iterations"].tolist(),
        "grad_rms": data["grad_rms"].tolist(),
        "torsional_stiffness": (float(data["torque"][1] / data["angle"][1]) if len(angles) > 1
                                and data["angle"][1] != 0 else None),
        "files": files,
    }


# -- fitting (issue 15) ---------------------------------------------------------
def recover_material(cfg, outdir: Path) -> dict:
    """``experiment=fit/recover_material``: the study is
    :func:`torchbundle.fit.recover_material` (params: its ``RECOVERY_DEFAULTS``)."""
    from ..fit import recover_material_job

    return recover_material_job(cfg, outdir)
