"""Cost of an implicit gradient against finite differences of re-solves (issue 15).

    python experiments/benchmarks/implicit_bench.py [--sizes 2x4x6 3x8x10] [--method auto]

For an axisymmetric bundle (the project's material, clamped + pinned,
N_x = 0.1, N_p = 0.1; sizes l x m x n) and the six parameters B_int, B_ext, K,
C1, N_x, N_p, it times, in one process:

* ``solve_cold``: one equilibrium from a seeded random start (SciPy L-BFGS-B
  to gtol 1e-8);
* ``solve_warm``: one re-solve from that minimum after a relative change of
  1e-4 in one parameter (what a finite difference costs), same gtol;
* ``implicit``: ``tb.implicit.attach`` (forms and factors or preconditions the
  Hessian and certifies the minimum) plus one backward pass of the mean end
  shortening, which gives all six derivatives;
* ``fd``: the 2 x 6 = 12 warm re-solves of central finite differences.

Each is the median of ``--repeat`` runs. The ratios say how many equilibrium
solves one implicit gradient costs.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

import torchbundle as tb
from torchbundle import implicit
from torchbundle.analysis import measures

P0 = {"B_int": 0.01, "B_ext": 0.1, "K": 0.07, "C1": 1e-3, "N_x": 0.1, "N_p": 0.1}


def build(p, l, m, n):
    lat = tb.AxisymmetricLattice(l, m, n, 1.0)
    return tb.Model(lat, [tb.Bending(p["B_int"], p["B_ext"]), tb.Springs(p["K"]), tb.NonOverlap(p["C1"], 4.0),
                          tb.AxialLoad(p["N_x"]), tb.RadialPinchLoad(p["N_p"])],
                    [tb.Clamped(100.0), tb.Pinned(100.0)])


def timed(fn, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def bench(l, m, n, method, repeat, gtol=1e-8):
    m0 = build(P0, l, m, n)
    t_cold, res = timed(lambda: tb.minimize(m0, m0.initial_state(0), method="scipy", gtol=gtol, max_iter=50000),
                        repeat)
    q0 = res.q
    mw = build(dict(P0, K=P0["K"] * (1 + 1e-4)), l, m, n)
    t_warm, resw = timed(lambda: tb.minimize(mw, q0, method="scipy", gtol=gtol, max_iter=50000), repeat)

    def grad():
        ps = {k: torch.tensor(v, dtype=torch.float64, requires_grad=True) for k, v in P0.items()}
        mm = build(ps, l, m, n)
        qa = implicit.attach(mm, q0, method=method)
        f = measures.end_shortening(mm.positions(qa), mm.lattice).mean()
        return torch.autograd.grad(f, list(ps.values()))
    grad()  # the first call pays one-time costs (vmap's first trace); the timed ones do not
    t_imp, g = timed(grad, repeat)
    solver = implicit.HessianSolver(m0, q0, method=method)

    def fd():
        for k in P0:
            for sgn in (1, -1):
                mm = build(dict(P0, **{k: P0[k] * (1 + sgn * 1e-4)}), l, m, n)
                tb.minimize(mm, q0, method="scipy", gtol=gtol, max_iter=50000)
    t_fd, _ = timed(fd, 1)
    N = 2 * l * m * n
    return {"size": f"{l}x{m}x{n}", "N": N, "method": solver.method, "hessian_products": solver.products,
            "cg_iterations": None, "solve_cold_s": t_cold, "solve_cold_iterations": int(res.iterations),
            "solve_warm_s": t_warm, "solve_warm_iterations": int(resw.iterations), "implicit_s": t_imp,
            "fd_12_resolves_s": t_fd, "implicit_over_cold": t_imp / t_cold, "implicit_over_warm": t_imp / t_warm,
            "fd_over_implicit": t_fd / t_imp}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", nargs="+", default=["2x4x6", "3x8x10"])
    ap.add_argument("--method", default="auto", choices=["auto", "dense", "cg"])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default="experiments/fit/results/implicit_bench.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows = []
    load0 = os.getloadavg()
    for s in args.sizes:
        l, m, n = map(int, s.split("x"))
        r = bench(l, m, n, args.method, args.repeat)
        rows.append(r)
        print(json.dumps(r))
    rec = {"rows": rows, "loadavg_start": load0, "loadavg_end": os.getloadavg(), "threads": 1,
           "torch": torch.__version__}
    print("| size | N | method | cold solve (s) | warm re-solve (s) | implicit gradient (s) | implicit / cold | "
          "implicit / warm | 12 FD re-solves (s) | FD / implicit |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['size']} | {r['N']} | {r['method']} | {r['solve_cold_s']:.3g} ({r['solve_cold_iterations']} it) | "
              f"{r['solve_warm_s']:.3g} ({r['solve_warm_iterations']} it) | {r['implicit_s']:.3g} | "
              f"{r['implicit_over_cold']:.2f} | {r['implicit_over_warm']:.2f} | {r['fd_12_resolves_s']:.3g} | "
              f"{r['fd_over_implicit']:.1f} |")
    print(f"load average {load0} -> {rec['loadavg_end']}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rec, indent=2))


if __name__ == "__main__":
    main()
