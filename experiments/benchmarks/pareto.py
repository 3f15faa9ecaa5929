"""Task 4: run time against error.

(a) Solvers × dtype × compiled/eager × gtol on one scene, all from the same
start: the axisymmetric 3×8×20 bundle (L = 6, B = 1/10, K = 0.01, Nx = 0.3,
Np = 0.05, clamped + pinned), a moderate load that stays in one basin. The
error is against a reference solved by Newton to gradient RMS 1e-10 in
float64, with its certificate (reported): the energy error relative to
|E_ref| and the largest node-position error.

(b) Discretisation error against n for the single pinned filament at
1.1·P_cr: end shortening against the elliptic-integral elastica.

    python experiments/benchmarks/pareto.py [--quick]
"""
from __future__ import annotations

import argparse
import copy
import time

import common  # noqa: F401  (threads first)
import numpy as np
import torch

import torchbundle as tb
from common import save, save_figure, table
from peer import C3, elastica_shortening, torchbundle_column
from sweep import newton_krylov


def scene(dtype=torch.float64) -> tb.Model:
    lat = tb.AxisymmetricLattice(3, 8, 20, 6.0, radius=1.0)
    return tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.3),
                          tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(1000.0), tb.Pinned(1000.0)], dtype=dtype)


def errors(ref_model, q, e_ref, x_ref) -> dict:
    q64 = torch.as_tensor(q).detach().to(torch.float64)
    with torch.no_grad():
        e = float(ref_model.energy(q64))
        x = ref_model.positions(q64)
    return dict(energy_error=abs(e - e_ref) / abs(e_ref), position_error=float((x - x_ref).abs().max()))


def run_one(label, fn, ref_model, e_ref, x_ref) -> dict:
    t = time.perf_counter()
    q, info = fn()
    wall = time.perf_counter() - t
    return dict(config=label, wall_s=wall, **info, **errors(ref_model, q, e_ref, x_ref))


def main(quick: bool = False) -> dict:
    ref_model = scene()
    q0 = ref_model.initial_state(0)
    t = time.perf_counter()
    ref = tb.minimize(ref_model, q0, method="newton", gtol=1e-10)  # certified (status), not wherever it stopped
    ref_wall = time.perf_counter() - t
    q_ref = ref.q
    e_ref = float(ref_model.energy(q_ref))
    with torch.no_grad():
        x_ref = ref_model.positions(q_ref)
    reference = dict(solver="newton", gtol_asked=1e-10, grad_rms=float(ref.grad_rms), status=ref.status,
                     min_eigenvalue=float(ref.min_eigenvalue), energy=e_ref, wall_s=ref_wall)

    gtols = (1e-3, 1e-5) if quick else (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)
    models = {"float64": scene(), "float32": scene(torch.float32)}
    compiled = {k: tb.compile(copy.deepcopy(m)) for k, m in models.items()}
    compile_s = {}
    for k, m in compiled.items():  # compile once, outside the timings: every solver's shapes
        t = time.perf_counter()
        for method in ("lbfgs", "scipy", "batched"):  # scipy: the unbatched energy_and_grad graph
            tb.minimize(m, q0.to(m.dtype), method=method, max_iter=2, on_nonfinite="return", certify=False)
        compile_s[k] = time.perf_counter() - t

    def tb_solver(model, method, gtol, certify=False):
        # L-BFGS rows as before (no certificate); Newton and auto rows as a user gets them
        def fn():
            r = tb.minimize(model, q0.to(model.dtype), method=method, gtol=gtol, max_iter=20000,
                            on_nonfinite="return", certify=certify)
            return r.q, dict(converged=bool(r.converged), evaluations=r.evaluations,
                             grad_rms=float(r.grad_rms))
        return fn

    def tk(gtol):
        def fn():
            r = newton_krylov(ref_model, q0, gtol=gtol)
            return r["q"], dict(converged=r["converged"], evaluations=r["evaluations"] + 2 * r["hessian_products"],
                                grad_rms=r["grad_rms"])
        return fn

    rows = []
    for gtol in gtols:
        configs = [("torch L-BFGS", "float64", "eager", tb_solver(models["float64"], "lbfgs", gtol)),
                   ("torch L-BFGS", "float64", "compiled", tb_solver(compiled["float64"], "lbfgs", gtol)),
                   ("SciPy L-BFGS-B", "float64", "eager", tb_solver(models["float64"], "scipy", gtol)),
                   ("SciPy L-BFGS-B", "float64", "compiled", tb_solver(compiled["float64"], "scipy", gtol)),
                   ("batched L-BFGS", "float64", "eager", tb_solver(models["float64"], "batched", gtol)),
                   ("batched L-BFGS", "float64", "compiled", tb_solver(compiled["float64"], "batched", gtol)),
                   ("trust-krylov", "float64", "eager", tk(gtol)),
                   ("Newton", "float64", "eager", tb_solver(models["float64"], "newton", gtol)),
                   ("auto (certified)", "float64", "eager", tb_solver(models["float64"], "auto", gtol, True))]
        if gtol >= 1e-5:  # float32 gradients bottom out near 1e-5 here
            configs += [("torch L-BFGS", "float32", "eager", tb_solver(models["float32"], "lbfgs", gtol)),
                        ("torch L-BFGS", "float32", "compiled", tb_solver(compiled["float32"], "lbfgs", gtol)),
                        ("batched L-BFGS", "float32", "eager", tb_solver(models["float32"], "batched", gtol)),
                        ("Newton", "float32", "eager", tb_solver(models["float32"], "newton", gtol))]
        for solver, dtype, mode, fn in configs:
            r = run_one(f"{solver} {dtype} {mode}", fn, ref_model, e_ref, x_ref)
            r.update(solver=solver, dtype=dtype, mode=mode, gtol=gtol)
            rows.append(r)
            print(f"  {r['config']:<36s} gtol {gtol:.0e}: {r['wall_s']:7.2f} s, energy error {r['energy_error']:.1e}, "
                  f"position error {r['position_error']:.1e}", flush=True)
    # Pareto front: no other run is both faster and more accurate (in position)
    for r in rows:
        r["pareto"] = not any(o["wall_s"] < r["wall_s"] and o["position_error"] < r["position_error"] for o in rows)

    # (b) discretisation of the elastica
    ns = (8, 16, 32) if quick else (8, 16, 32, 64, 128)
    elastica = []
    for n in ns:
        r = torchbundle_column(n, gtol=1e-7, method="scipy", c3=C3)
        j = torchbundle_column(n, gtol=1e-7, method="scipy", c3=C3, coordinates="joints")
        elastica.append(dict(n=n, shortening=r["shortening"], exact=r["exact"], rel_error=r["rel_error"],
                             wall_s=r["wall_s"], evaluations=r["evaluations"], converged=r["converged"],
                             joints_wall_s=j["wall_s"], joints_evaluations=j["evaluations"],
                             joints_converged=j["converged"], joints_rel_error=j["rel_error"]))
    errs = [e["rel_error"] for e in elastica]
    order = -float(np.polyfit(np.log(ns), np.log(errs), 1)[0]) if len(ns) > 1 else float("nan")
    out = dict(reference=reference, rows=rows, compile_s=compile_s, elastica=elastica, elastica_order=order,
               elastica_exact=elastica_shortening(1.1))
    save("pareto", out)
    plot(rows)
    print("\n## Run time against error (3x8x20 bundle, Nx = 0.3, seed 0; reference: Newton, gradient RMS "
          f"{reference['grad_rms']:.1e}, {reference['status']})")
    print(table(rows, ["solver", "dtype", "mode", "gtol", "wall_s", "evaluations", "energy_error", "position_error",
                       "converged", "pareto"],
                {"gtol": ".0e", "wall_s": ".2f", "energy_error": ".1e", "position_error": ".1e"}))
    print(f"(compile time, excluded above: {', '.join(f'{k} {v:.1f} s' for k, v in compile_s.items())})")
    print(f"\n## Elastica at 1.1 P_cr: discretisation error against n (SciPy L-BFGS-B, gtol 1e-7, eager, "
          f"Pinned({C3:g}); in the edge angles and in joint coordinates)")
    print(table(elastica, ["n", "shortening", "exact", "rel_error", "wall_s", "evaluations", "converged",
                           "joints_wall_s", "joints_evaluations", "joints_converged", "joints_rel_error"],
                {"shortening": ".6f", "exact": ".6f", "rel_error": ".2e", "wall_s": ".2f", "joints_wall_s": ".2f",
                 "joints_rel_error": ".2e"}))
    print(f"observed order: error ~ n^-{order:.2f}")
    return out


def plot(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    groups = sorted({r["config"] for r in rows})
    markers = "osD^v<>phX*"
    for i, g in enumerate(groups):
        rs = sorted((r for r in rows if r["config"] == g), key=lambda r: r["gtol"], reverse=True)
        for ax, key in zip(axes, ("position_error", "energy_error")):
            ax.plot([r["wall_s"] for r in rs], [max(r[key], 1e-17) for r in rs], marker=markers[i % len(markers)],
                    ls="-" if "float64" in g else "--", label=g)
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["wall_s"])
    axes[0].plot([r["wall_s"] for r in front], [max(r["position_error"], 1e-17) for r in front], "k:", lw=2,
                 label="Pareto front")
    for ax, key in zip(axes, ("max node-position error", "relative energy error")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel(key)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Run time against error (3x8x20 bundle, Nx = 0.3), one thread")
    save_figure(fig, "pareto.png")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
