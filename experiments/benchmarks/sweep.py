"""Task 3: a thesis-sized sweep. 80 scenes of the axisymmetric 5×15 bundle,
n = 40 (Nx in [0.1, 0.8] × 4 seeds, Np from conf/, clamped + pinned), each
solved to a gradient RMS of 1e-5 by SciPy's trust-krylov (Newton-Krylov with
autograd Hessian-vector products, :func:`torchbundle.scipy_hessp`), two
worker processes of one thread each on the 2-core machine.

L-BFGS is not used here: on this scene (C3 = 1000 against K = 0.01) it is
still at a gradient RMS of ~2e-2 after 4,000 iterations (MODEL.md §6 saw the
same), while the Newton-Krylov solve converges in 10-300 iterations.

    python experiments/benchmarks/sweep.py [--quick] [--workers 2] [--budget 570] [--cap 25]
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


def _scene(args) -> dict:
    nx, seed, deadline, cap = args
    torch.set_num_threads(1)
    model = thesis_model(nx=nx, every_term=False)
    q0 = model.initial_state(seed)
    r = newton_krylov(model, q0, deadline=min(deadline, time.time() + cap))
    x = model.positions(torch.as_tensor(r.pop("q")))
    r.update(nx=nx, seed=seed, shortening=float(1 - (x[:, -1, 0] - x[:, 0, 0]).mean() / model.lattice.length))
    return r


def main(quick: bool = False, workers: int = 2, budget: float = 570.0, cap: float = 25.0) -> dict:
    nxs = np.linspace(0.1, 0.8, 2 if quick else 20)
    seeds = range(2 if quick else 4)
    t0 = time.perf_counter()
    deadline = time.time() + budget
    # Smallest loads first: those converge in seconds; the large loads collapse the
    # bundle (MODEL.md §6) and take minutes, so each scene has at most `cap` seconds.
    tasks = sorted(((float(nx), s, deadline, cap) for nx in nxs for s in seeds), key=lambda a: a[0])
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as pool:
        rows = list(pool.map(_scene, tasks))
    wall = time.perf_counter() - t0
    rows.sort(key=lambda r: (r["nx"], r["seed"]))
    conv = sum(r["converged"] for r in rows) / len(rows)
    out = dict(rows=rows, wall_s=wall, scenes=len(rows), fraction_converged=conv, workers=workers, budget_s=budget,
               cap_per_scene_s=cap,
               gtol=GTOL, scene=common.scene_defaults(), solver="scipy trust-krylov + autograd Hessian-vector products")
    save("sweep", out)
    print(f"## Sweep: {len(rows)} scenes (5x15, n=40), {workers} workers: {wall:.1f} s wall, "
          f"{conv:.0%} converged to gradient RMS <= {GTOL:g}")
    print(table(rows, ["nx", "seed", "converged", "grad_rms", "energy", "shortening", "evaluations",
                       "hessian_products", "wall_s"],
                {"nx": ".3f", "grad_rms": ".2e", "energy": ".6g", "shortening": ".4f", "wall_s": ".1f"}))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--budget", type=float, default=570.0, help="seconds before unfinished scenes are stopped")
    ap.add_argument("--cap", type=float, default=25.0, help="seconds at most for one scene")
    a = ap.parse_args()
    main(a.quick, a.workers, a.budget, a.cap)
