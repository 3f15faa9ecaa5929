"""The solver issue's targets: convergence to a certified minimum with the
default method, and its speed against eager torch L-BFGS, same process.

(a) The 15 thesis scenes (conf/experiment/thesis/), each from its seed:
    eager torch L-BFGS (certify=False: what every solve was before) to gtol
    1e-5 and to 1e-8 (capped at --cap seconds), and method="auto" (with its
    certificate) to 1e-5 and 1e-8. Medians of the wall times and their ratios.
(b) Single filaments with the thesis clamp, Clamped(C3) + Pinned(C3) at C3 =
    1e3 and 1e4 (B = 0.7, L = 2.3, n = 56, 1.07 and 1.12 clamped-clamped
    Euler loads): auto to 1e-8 against torch L-BFGS (capped).
(c) The pinned column at 4 P_cr from a first-mode imperfection (n = 32):
    where each method ends and its certificate.
(d) float32 fig8_3: node distance of the float32 auto solve from the float64 minimum.
(a') the same 15 scenes with ``auto`` again, after one compile of each
    distinct structure in this process (timed): its L-BFGS stage then runs
    compiled (section 7 of the README).
(e) --grid: the phase-diagram grid (N_x 0..0.8 x N_p 0..0.2, 45 scenes) with
    auto to 1e-8, scene by scene.

    python experiments/benchmarks/solver.py [--quick] [--grid] [--cap 120]
"""
from __future__ import annotations

import argparse
import math
import statistics
import time

import common  # noqa: F401  (threads first)
import torch

import torchbundle as tb
from common import save, table


def thesis_scenes():
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli
    from torchbundle.app import config as _config

    _config.register()
    names = sorted(p.stem for p in (cli.CONF_DIR / "experiment" / "thesis").glob("*.yaml"))
    out = []
    # the scenes as measured in section 7: the 2026 per-node calibration (material=thesis_per_node,
    # its lengths and 6.11/6.12's per-node K), not the recalibrated per-length defaults
    import importlib.util
    import pathlib

    spec = importlib.util.spec_from_file_location(
        "remeasure", pathlib.Path(__file__).resolve().parents[1] / "calibration" / "remeasure.py")
    rm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rm)
    overrides = {name: rm.per_node_overrides(name) for name in names}  # composes: outside the context below
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        for name in names:
            cfg = compose(config_name="config", overrides=[f"experiment=thesis/{name}", *overrides[name]])
            out.append((name, cfg, cli.build_model(cfg)))
    return out


def timed(model, q0, **kw):
    t = time.perf_counter()
    r = tb.minimize(model, q0, on_nonfinite="return", **kw)
    return time.perf_counter() - t, r


def record(wall, r) -> dict:
    return dict(wall_s=wall, status=r.status, grad_rms=float(r.grad_rms), iterations=int(r.iterations),
                evaluations=int(r.evaluations), stable=None if r.stable is None else bool(r.stable),
                min_eigenvalue=None if r.min_eigenvalue is None else float(r.min_eigenvalue),
                stages=list(r.stages), message=r.message)


def thesis(quick: bool, cap: float) -> dict:
    rows = []
    scenes = thesis_scenes()
    if quick:
        scenes = scenes[:3]
    for name, cfg, model in scenes:
        q0 = model.initial_state(int(cfg.seed))
        row = dict(scene=name, N=q0.numel())
        for key, kw in (("lbfgs_1e-5", dict(method="lbfgs", gtol=1e-5, certify=False)),
                        ("auto_1e-5", dict(method="auto", gtol=1e-5)),
                        ("lbfgs_1e-8", dict(method="lbfgs", gtol=1e-8, certify=False, time_limit=cap)),
                        ("auto_1e-8", dict(method="auto", gtol=1e-8))):
            wall, r = timed(model, q0, **kw)
            row[key] = record(wall, r)
            if key.startswith("auto"):
                row["q" + key[-4:]] = r.q
        # how far the 1e-5 minimum is from the 1e-8 one (largest node distance / L)
        row["distance_1e-5_to_1e-8"] = float((model.positions(row.pop("q1e-5")) - model.positions(row.pop("q1e-8")))
                                             .abs().max()) / float(model.lattice.length)
        print(f"  {name:<24s} lbfgs 1e-5 {row['lbfgs_1e-5']['wall_s']:6.1f} s | auto 1e-5 {row['auto_1e-5']['wall_s']:6.1f} s "
              f"{row['auto_1e-5']['status']} | lbfgs 1e-8 {row['lbfgs_1e-8']['wall_s']:6.1f} s "
              f"{row['lbfgs_1e-8']['status']} | auto 1e-8 {row['auto_1e-8']['wall_s']:6.1f} s "
              f"{row['auto_1e-8']['status']} gRMS {row['auto_1e-8']['grad_rms']:.1e}; 1e-5 state "
              f"{row['distance_1e-5_to_1e-8']:.1e} L from the 1e-8 one", flush=True)
        rows.append(row)
    med = {k: statistics.median(r[k]["wall_s"] for r in rows) for k in ("lbfgs_1e-5", "auto_1e-5", "lbfgs_1e-8",
                                                                         "auto_1e-8")}
    reached = sum(r["lbfgs_1e-8"]["status"] != "not_converged" for r in rows)
    summary = dict(median_s=med, speedup_1e5=med["lbfgs_1e-5"] / med["auto_1e-5"],
                   speedup_1e8=med["lbfgs_1e-8"] / med["auto_1e-8"], lbfgs_reached_1e8=f"{reached}/{len(rows)}",
                   auto_certified_1e8=f"{sum(r['auto_1e-8']['status'] == 'converged' for r in rows)}/{len(rows)}",
                   cap_s=cap)
    trows = [dict(scene=r["scene"], **{k: f"{r[k]['wall_s']:.2f} {r[k]['status']}" for k in med}) for r in rows]
    print(table(trows, list(trows[0])))
    print(f"  medians {med}; auto speed-up {summary['speedup_1e5']:.2f}x at 1e-5, {summary['speedup_1e8']:.2f}x at "
          f"1e-8 (L-BFGS reached 1e-8 in {reached}/{len(rows)} within {cap:.0f} s)", flush=True)
    warm = warm_pass(scenes, rows, med)
    return dict(rows=rows, summary=summary, warm=warm)


def warm_pass(scenes, rows, med) -> dict:
    """auto again, once a graph of each scene's structure is in the process.

    Each distinct structure is compiled once (tb.compile on a copy, one
    energy-and-gradient call), timed; then ``auto`` finds the graph at hand
    (tb.compiling.in_process) and runs its L-BFGS stage compiled. This is
    the case of a sweep, a continuation or a phase diagram, where many
    scenes share a structure; the compile times say what the first scene of
    each structure pays."""
    import copy

    from torchbundle.compiling import in_process
    compiles = []
    for name, cfg, model in scenes:
        if not in_process(model):
            t = time.perf_counter()
            tb.compile(copy.deepcopy(model)).energy_and_grad(model.initial_state(int(cfg.seed)))
            compiles.append(dict(scene=name, compile_s=time.perf_counter() - t))
            print(f"  compiled the structure of {name} in {compiles[-1]['compile_s']:.1f} s", flush=True)
    for (name, cfg, model), row in zip(scenes, rows):
        q0 = model.initial_state(int(cfg.seed))
        for key, gtol in (("auto_warm_1e-5", 1e-5), ("auto_warm_1e-8", 1e-8)):
            wall, r = timed(model, q0, method="auto", gtol=gtol)
            row[key] = record(wall, r)
        print(f"  {name:<24s} warm auto 1e-5 {row['auto_warm_1e-5']['wall_s']:6.2f} s {row['auto_warm_1e-5']['status']}"
              f" {row['auto_warm_1e-5']['stages']} | 1e-8 {row['auto_warm_1e-8']['wall_s']:6.2f} s "
              f"{row['auto_warm_1e-8']['status']} gRMS {row['auto_warm_1e-8']['grad_rms']:.1e}", flush=True)
    wmed = {k: statistics.median(r[k]["wall_s"] for r in rows) for k in ("auto_warm_1e-5", "auto_warm_1e-8")}
    total = sum(c["compile_s"] for c in compiles)
    out = dict(compiles=compiles, compile_total_s=total, median_s=wmed,
               speedup_1e5=med["lbfgs_1e-5"] / wmed["auto_warm_1e-5"],
               speedup_1e8=med["lbfgs_1e-8"] / wmed["auto_warm_1e-8"],
               certified_1e8=f"{sum(r['auto_warm_1e-8']['status'] == 'converged' for r in rows)}/{len(rows)}")
    print(f"  warm medians {wmed}: {out['speedup_1e5']:.2f}x at 1e-5, {out['speedup_1e8']:.2f}x at 1e-8 against "
          f"eager L-BFGS; {len(compiles)} structures compiled in {total:.0f} s", flush=True)
    return out


def filaments(cap: float) -> list:
    out = []
    B, L, n = 0.7, 2.3, 56
    p_cc = 4 * math.pi ** 2 * B / L ** 2
    for c3 in (1e3, 1e4):
        for ratio in (1.07, 1.12):
            lat = tb.CartesianLattice(1, 1, n, L)
            model = tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(ratio * p_cc)],
                             boundary=[tb.Clamped(c3), tb.Pinned(c3)])
            q0 = model.initial_state(0)
            w_a, r_a = timed(model, q0, method="auto", gtol=1e-8)
            w_l, r_l = timed(model, q0, method="lbfgs", gtol=1e-8, certify=False, time_limit=cap)
            row = dict(c3=c3, ratio=ratio, auto=record(w_a, r_a), lbfgs=record(w_l, r_l))
            print(f"  C3 {c3:.0e} at {ratio} P_cc: auto {w_a:.2f} s {r_a.status} gRMS {float(r_a.grad_rms):.1e} | "
                  f"lbfgs {w_l:.1f} s {r_l.status} gRMS {float(r_l.grad_rms):.1e}", flush=True)
            out.append(row)
    return out


def saddle() -> list:
    n, P = 32, math.pi ** 2
    model = tb.Model(tb.CartesianLattice(1, 1, n, 1.0), [tb.Bending(1.0, 1.0), tb.AxialLoad(4 * P)],
                     boundary=tb.Pinned(1e3))  # c3 as measured (the default was 1e3 then)
    s = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    q0 = torch.zeros(model.state_shape, dtype=torch.float64)
    q0[0, 0] = 0.01 * math.pi * torch.cos(math.pi * s)
    out = []
    for method, escape in (("lbfgs", False), ("lbfgs", True), ("auto", True)):
        wall, r = timed(model, q0, method=method, gtol=1e-7, escape=escape)
        short = 1.0 - float(model.positions(r.q)[0, -1, 0])
        out.append(dict(method=method, escape=escape, shortening=short, **record(wall, r)))
        print(f"  4 P_cr first mode, {method} escape={escape}: {r.status}, lowest eigenvalue "
              f"{float(r.min_eigenvalue) if r.min_eigenvalue is not None else float('nan'):.3e}, "
              f"end shortening {short:.4f} L, {wall:.2f} s", flush=True)
    return out


def float32(scenes) -> dict:
    name, cfg, m64 = next(s for s in scenes if s[0] == "fig8_3_torsional")
    from torchbundle.app import cli
    m32 = cli.build_model(cfg, dtype=torch.float32)
    q0 = m64.initial_state(int(cfg.seed))
    w64, r64 = timed(m64, q0, method="auto", gtol=1e-10)
    w32, r32 = timed(m32, q0.float(), method="auto", gtol=3e-6)
    d = float((m64.positions(r64.q) - m64.positions(r32.q.double())).abs().max())
    print(f"  fig8_3 float32 auto (gtol 3e-6): {r32.status}, {w32:.1f} s; node distance from the float64 minimum "
          f"{d:.2e} (target 1e-4)", flush=True)
    return dict(node_distance=d, float32=record(w32, r32), float64=record(w64, r64))


def grid() -> list:
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli
    out = []
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        # the per-node grid of section 7 (its N_x, N_p are per node)
        base = compose(config_name="config", overrides=["lattice=axisymmetric", "material=thesis_per_node",
                                                        "lattice.length=1.4"])
    for nx in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8):
        for np_ in (0.0, 0.05, 0.1, 0.15, 0.2):
            model = cli.build_model(base, nx=nx, np=np_)
            wall, r = timed(model, model.initial_state(0), method="auto", gtol=1e-8)
            out.append(dict(nx=nx, np=np_, **record(wall, r)))
            print(f"  Nx {nx:.1f} Np {np_:.2f}: {r.status} gRMS {float(r.grad_rms):.1e} {wall:.1f} s", flush=True)
    return out


def main(quick=False, cap=120.0, with_grid=False) -> dict:
    from common import machine
    out = dict(machine=machine())
    print("(a) thesis scenes", flush=True)
    out["thesis"] = thesis(quick, cap)
    print("(b) thesis clamp, single filaments", flush=True)
    out["filaments"] = filaments(cap if not quick else 20.0)
    print("(c) saddle", flush=True)
    out["saddle"] = saddle()
    print("(d) float32", flush=True)
    out["float32"] = float32(thesis_scenes())
    if with_grid:
        print("(e) phase-diagram grid", flush=True)
        out["grid"] = grid()
    save("solver", out)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--grid", action="store_true")
    ap.add_argument("--cap", type=float, default=120.0)
    a = ap.parse_args()
    main(a.quick, a.cap, a.grid)
