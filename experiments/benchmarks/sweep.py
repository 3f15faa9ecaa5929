"""Task 3: a thesis-sized sweep. 80 scenes of the axisymmetric 5×15 bundle,
n = 40 (Nx in [0.1, 0.8] × 4 seeds; material, Np, L and radius from conf/,
clamped + pinned), each solved to a gradient RMS of 1e-5. Two worker
processes of one thread each (the machine has 2 cores), each solving its 40
scenes as one batch with the batched L-BFGS on a compiled model
(``tb.compile``; the compile is inside the wall time; ``--eager`` leaves it out).

``--method newton-krylov`` solves scene by scene with SciPy's trust-krylov
and autograd Hessian-vector products instead: on the calibrated scene it is
slower than L-BFGS (about 800 products for Nx = 0.1), but on the stiffer
docs/model.md §7 probe (C3 = 1000, L = 24) L-BFGS stalls near a gradient RMS of
2e-2 after 4,000 iterations, where trust-krylov converges in 10-300 iterations.

    python experiments/benchmarks/sweep.py [--quick] [--workers 2] [--budget 570] [--method batched] [--eager]
"""
from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor

import common  # noqa: F401  (threads first)
import numpy as np
import torch

import torchbundle as tb
from common import save, table, thesis_model

GTOL = 1e-5


class _OutOfTime(Exception):
    pass


def newton_krylov(model: tb.Model, q0: torch.Tensor, gtol: float = GTOL, deadline: float | None = None,
                  maxiter: int = 2000) -> dict:
    """SciPy trust-krylov on the model from q0, stopped at gradient RMS <= gtol
    (SciPy's own test is on the gradient norm: gtol·sqrt(N)), or at ``deadline``
    (time.time()), keeping the best state seen."""
    import scipy.optimize

    fun, hessp = tb.scipy_objective(model, q0.shape), tb.scipy_hessp(model, q0.shape)
    best = {"f": math.inf, "x": q0.numpy().ravel().copy(), "rms": math.inf}
    counts = {"f": 0, "h": 0}

    def f(x):
        if deadline is not None and time.time() > deadline:
            raise _OutOfTime
        e, g = fun(x)
        counts["f"] += 1
        if math.isfinite(e) and e <= best["f"]:
            best.update(f=e, x=x.copy(), rms=float(np.sqrt(np.mean(g * g))))
        return e, g

    def h(x, p):
        if deadline is not None and time.time() > deadline:
            raise _OutOfTime
        counts["h"] += 1
        return hessp(x, p)

    t0 = time.perf_counter()
    message = ""
    try:
        res = scipy.optimize.minimize(f, q0.numpy().ravel(), jac=True, hessp=h, method="trust-krylov",
                                      options=dict(gtol=gtol * math.sqrt(q0.numel()), maxiter=maxiter))
        message = str(res.message)
    except _OutOfTime:
        message = "out of time"
    return dict(q=best["x"].reshape(q0.shape), energy=best["f"], grad_rms=best["rms"], converged=best["rms"] <= gtol,
                evaluations=counts["f"], hessian_products=counts["h"], wall_s=time.perf_counter() - t0,
                message=message)


def _batch(args) -> list[dict]:
    """One worker: its scenes as one batch (per-scene Nx and seed), batched L-BFGS."""
    scenes, deadline, method, compiled = args
    torch.set_num_threads(1)
    nx = torch.tensor([a for a, _ in scenes], dtype=torch.float64)
    model = thesis_model(nx=nx, every_term=False)
    q0 = model.initial_state([s for _, s in scenes])
    t0 = time.perf_counter()
    if compiled and method == "batched":
        tb.compile(model)  # the whole batch each step: one graph, compiled on the first evaluation
    if method == "newton-krylov":
        res = [newton_krylov(model.select(i), q0[i], deadline=deadline) for i in range(len(scenes))]
        q = torch.stack([torch.as_tensor(r["q"]) for r in res])
        info = [dict(converged=r["converged"], grad_rms=r["grad_rms"], energy=r["energy"],
                     iterations=r["evaluations"]) for r in res]
    else:
        # certify=False: the L-BFGS engine alone, as measured before the
        # certificate existed (a certificate costs one Hessian assembly a scene)
        r = tb.minimize(model, q0, method="batched", gtol=GTOL, max_iter=20000,
                        time_limit=max(deadline - time.time(), 1.0), on_nonfinite="return", certify=False)
        q = r.q
        info = [dict(converged=bool(r.converged[i]), grad_rms=float(r.grad_rms[i]), energy=float(r.energy[i]),
                     iterations=int(r.iterations[i])) for i in range(len(scenes))]
    wall = time.perf_counter() - t0
    with torch.no_grad():
        x = model.positions(q)
    short = 1 - (x[..., -1, 0] - x[..., 0, 0]).mean(-1) / model.lattice.length
    return [dict(nx=a, seed=s, shortening=float(short[i]), batch_wall_s=wall, compiled=bool(compiled), **info[i])
            for i, (a, s) in enumerate(scenes)]


def main(quick: bool = False, workers: int = 2, budget: float = 570.0, method: str = "batched",
         compiled: bool = True) -> dict:
    nxs = np.linspace(0.1, 0.8, 2 if quick else 20)
    seeds = range(2 if quick else 4)
    scenes = [(float(a), s) for a in nxs for s in seeds]
    t0 = time.perf_counter()
    deadline = time.time() + budget
    # Interleaved, so each worker's batch spans the whole load range.
    parts = [(scenes[w::workers], deadline, method, compiled) for w in range(workers)]
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as pool:
        rows = [r for part in pool.map(_batch, parts) for r in part]
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: (r["nx"], r["seed"]))
    conv = sum(r["converged"] for r in rows) / len(rows)
    out = dict(rows=rows, wall_s=wall, scenes=len(rows), fraction_converged=conv, workers=workers, budget_s=budget,
               gtol=GTOL, scene=common.scene_defaults(), solver=method, compiled=compiled)
    save("sweep", out)
    print(f"## Sweep: {len(rows)} scenes (5x15, n=40), {method}{' compiled' if compiled else ''}, "
          f"{workers} workers x {len(parts[0][0])} scenes: "
          f"{wall:.1f} s wall, {conv:.0%} converged to gradient RMS <= {GTOL:g}")
    print(table(rows, ["nx", "seed", "converged", "grad_rms", "energy", "shortening", "iterations"],
                {"nx": ".3f", "grad_rms": ".2e", "energy": ".6g", "shortening": ".4f"}))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--budget", type=float, default=570.0, help="seconds before unfinished scenes are stopped")
    ap.add_argument("--method", choices=["batched", "newton-krylov"], default="batched")
    ap.add_argument("--eager", action="store_true", help="do not compile the model (batched method)")
    a = ap.parse_args()
    main(a.quick, a.workers, a.budget, a.method, compiled=not a.eager)
