"""Task 5: evaluation time, solve time and peak memory against node count, up
to about 10⁶ nodes: (a) one scene on ever larger axisymmetric lattices, (b) a
batch of S thesis scenes (5×15, n = 40: 3,075 nodes each). Each size runs in
its own subprocess, so that its peak resident memory (the VmHWM of
/proc/self/status) is its own. "Solve time" is the wall time of 10 batched L-BFGS iterations (the
cost per iteration; the number of iterations to convergence is a property
of the scene's conditioning, not of the implementation).

    python experiments/benchmarks/scaling.py [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

SINGLE = [(5, 15, 40), (10, 30, 40), (20, 60, 40), (40, 120, 40), (60, 180, 80)]  # (l, m, n)
BATCH = [1, 4, 16, 64, 325]


def child(kind: str, size: str) -> dict:
    import common  # noqa: F401  (threads first)
    import torch

    import torchbundle as tb
    from common import thesis_model

    if kind == "single":
        l, m, n = (int(v) for v in size.split("x"))
        model = thesis_model(l=l, m=m, n=n)
        q = model.initial_state(0)
        S = 1
    else:
        S = int(size)
        model = thesis_model(nx=torch.linspace(0.1, 0.4, S, dtype=torch.float64) if S > 1 else 0.3)
        q = model.initial_state(list(range(S)))
    nodes = S * model.lattice.num_filaments * (model.lattice.n + 1)
    model.energy_and_grad(q)
    evals = []
    for _ in range(3):
        t = time.perf_counter()
        model.energy_and_grad(q)
        evals.append(time.perf_counter() - t)
    t = time.perf_counter()
    res = tb.minimize(model, q if q.ndim == 4 else q[None], method="batched", max_iter=10, on_nonfinite="return", certify=False)
    solve = time.perf_counter() - t
    rss = peak_rss_mib()
    return dict(kind=kind, size=size, scenes=S, nodes=nodes, eval_s=min(evals), solve10_s=solve,
                evaluations=res.evaluations, peak_rss_mib=rss)


def peak_rss_mib() -> float:
    """This process's peak resident memory, MiB: VmHWM, the high-water mark of
    its own address space. (getrusage's ru_maxrss also keeps the parent's RSS
    from before exec on Linux, so a child of a big benchmark process read 523
    MiB for every size.)"""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def run_child(kind, size) -> dict:
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--child", kind, str(size)], capture_output=True,
                         text=True, env=dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1"))
    if out.returncode != 0:
        return dict(kind=kind, size=str(size), error=out.stderr[-500:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def fit(rows, key) -> float:
    """Exponent p of key ∝ nodes^p, fitted over sizes of 10⁴ nodes and more
    (below that the fixed per-operator cost dominates)."""
    pts = [(r["nodes"], r[key]) for r in rows if "error" not in r and r["nodes"] >= 1e4]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def main(quick: bool = False) -> dict:
    sys.path.insert(0, HERE)
    from common import save, table

    single = SINGLE[:3] if quick else SINGLE
    batch = BATCH[:3] if quick else BATCH
    base = run_child("batch", 1)  # memory of the interpreter, torch and the smallest scene
    rows = []
    for lmn in single:
        rows.append(run_child("single", "x".join(map(str, lmn))))
        print(rows[-1], flush=True)
    for S in batch:
        rows.append(run_child("batch", S))
        print(rows[-1], flush=True)
    for r in rows:
        if "error" not in r:
            r["extra_rss_mib"] = r["peak_rss_mib"] - base["peak_rss_mib"]
            r["bytes_per_node"] = max(r["extra_rss_mib"], 0) * 2 ** 20 / r["nodes"]
    exps = {}
    for kind in ("single", "batch"):
        rs = [r for r in rows if r.get("kind") == kind]
        exps[kind] = dict(eval=fit(rs, "eval_s"), solve=fit(rs, "solve10_s"),
                          memory=fit([r for r in rs if r.get("extra_rss_mib", 0) > 0], "extra_rss_mib"))
    out = dict(rows=rows, exponents=exps, baseline_rss_mib=base.get("peak_rss_mib"))
    save("scaling", out)
    plot(rows)
    print("## Scaling with node count (eager float64, one thread)")
    print(table(rows, ["kind", "size", "nodes", "eval_s", "solve10_s", "peak_rss_mib", "extra_rss_mib",
                       "bytes_per_node"],
                {"eval_s": ".4f", "solve10_s": ".2f", "peak_rss_mib": ".0f", "extra_rss_mib": ".0f",
                 "bytes_per_node": ".0f"}))
    for kind, e in exps.items():
        print(f"{kind}: eval ∝ nodes^{e['eval']:.2f}, 10 iterations ∝ nodes^{e['solve']:.2f}, "
              f"memory ∝ nodes^{e['memory']:.2f} (fitted over >= 1e4 nodes)")
    return out


def plot(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from common import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for kind, mk in (("single", "o-"), ("batch", "s--")):
        rs = sorted((r for r in rows if r.get("kind") == kind and "error" not in r), key=lambda r: r["nodes"])
        n = [r["nodes"] for r in rs]
        axes[0].loglog(n, [r["eval_s"] for r in rs], mk, label=f"{kind}: energy + gradient")
        axes[0].loglog(n, [r["solve10_s"] / 10 for r in rs], mk, alpha=0.5, label=f"{kind}: one L-BFGS iteration")
        axes[1].loglog(n, [max(r["extra_rss_mib"], 1e-1) for r in rs], mk, label=kind)
    axes[0].set_ylabel("seconds")
    axes[1].set_ylabel("peak RSS above baseline [MiB]")
    for ax in axes:
        ax.set_xlabel("nodes")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, "scaling.png")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--child", nargs=2, metavar=("KIND", "SIZE"))
    a = ap.parse_args()
    if a.child:
        sys.path.insert(0, HERE)
        print(json.dumps(child(*a.child)))
    else:
        main(a.quick)
