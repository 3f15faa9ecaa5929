"""Issue 21's targets: certified solves whose cost grows linearly in the unknowns.

Each case runs in a fresh process (so its peak memory is its own), with one
torch thread, the command line's defaults (material=per_length, the joint
clamp), ``tb.minimize(method=...)`` to ``--gtol`` from ``model.initial_state(seed)``
with the certificate, and records the wall time (solve and certificate),
the status, the lowest eigenvalue and the peak resident memory.

(n)    fig8_3 at n = 12, 24, 48, 96, 192;
(w)    the axisymmetric bundle widened at n = 12 under fig8_3's loads: 5x15,
       10x30, 20x60 rings x sectors (75, 300, 1,200 filaments), the radius
       growing with the rings (radius = rings / 5);
(hex)  a hexagonal fascicle of 18 rings (1,027 filaments, spacing 0.25,
       radius 4.5, length 2) at n = 24 under an axial load N_x = 0.3 and a
       radial pinch N_p = 0.05;
(t)    the 15 thesis scenes at n = 12 to 1e-8: auto (newton_krylov) against
       auto as it was before issue 21 (the assembled Newton, or L-BFGS then
       Newton), imported from --old-tree, a checkout of that commit;
(f)    the first solve of each thesis scene in a fresh process to 1e-5: auto
       (certified) against eager torch L-BFGS (uncertified, as before).

    git worktree add --detach ../old 6a513e0   # auto before issue 21, for (t)
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python experiments/benchmarks/scale.py [--cases n w hex t f] \\
        [--old-tree ../old] [--quick] [--method auto]

writes results/scale.json (resumable: a case already there is skipped) and
results/scale.png (time and peak memory against the unknowns, log-log, with
the fitted exponents).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).parent
OUT = HERE / "results" / "scale.json"

ONE = r"""
import json, sys, time
import torch
torch.set_num_threads(1)
t_import = time.perf_counter()
import torchbundle as tb
from hydra import compose, initialize_config_dir
from torchbundle.app import cli
spec = json.loads(sys.argv[1])
t0 = time.perf_counter()
with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
    cfg = compose(config_name="config", overrides=spec["overrides"] + ["render=off"])
model = cli.build_model(cfg)
t_build = time.perf_counter() - t0
q0 = model.initial_state(int(cfg.seed), float(cfg.solver.amplitude))
def status_kb(key):  # read here, not from torchbundle: --old-tree's has no memory module
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1]) * 1024
baseline = status_kb("VmRSS")
open("/proc/self/clear_refs", "w").write("5")
t = time.perf_counter()
res = tb.minimize(model, q0, method=spec["method"], gtol=spec["gtol"], max_iter=100000,
                  time_limit=spec.get("time_limit"), on_nonfinite="return", certify=spec.get("certify", True))
wall = time.perf_counter() - t
print(json.dumps(dict(N=int(q0.numel()), F=model.lattice.num_filaments, n=model.lattice.n, wall_s=wall,
                      build_s=t_build, import_s=t0 - t_import, status=res.status, stages=res.stages,
                      energy=float(res.energy), grad_rms=float(res.grad_rms), iterations=int(res.iterations),
                      min_eigenvalue=None if res.min_eigenvalue is None else float(res.min_eigenvalue),
                      peak_memory_gb=status_kb("VmHWM") / 2**30,
                      baseline_gb=None if baseline is None else baseline / 2**30,
                      message=res.message, stats=getattr(res, "stats", {}))))
"""


def cases(which, quick, method, old):
    out = []
    if "n" in which:
        for n in ([12, 24] if quick else [12, 24, 48, 96, 192]):
            out.append((f"n/fig8_3/n={n}", ["experiment=thesis/fig8_3_torsional", f"lattice.n={n}"], method))
    if "w" in which:
        for rings, sectors in ([(5, 15)] if quick else [(5, 15), (10, 30), (20, 60)]):
            out.append((f"w/axisymmetric/{rings}x{sectors}",
                        ["experiment=thesis/fig8_3_torsional", f"lattice.l={rings}", f"lattice.m={sectors}",
                         f"lattice.radius={rings / 5}"], method))
    if "hex" in which:
        rings, n = (6, 12) if quick else (18, 24)
        out.append((f"hex/{rings}rings/n={n}", ["lattice=hexagonal", f"lattice.rings={rings}", f"lattice.n={n}",
                                                  "lattice.length=2.0", "loads.nx=0.3", "loads.np=0.05"],
                    method))
    conf = pathlib.Path(__file__).resolve().parents[2] / "torchbundle" / "conf" / "experiment" / "thesis"
    names = sorted(p.stem for p in conf.glob("*.yaml"))[:3 if quick else None]
    if "t" in which:  # to gtol 1e-8, certified: auto now against auto as it was (--old-tree)
        for name in names:
            for m in (method, old):
                out.append((f"t/{name}/{m}", [f"experiment=thesis/{name}"], m))
    if "f" in which:  # the first solve in a fresh process, to gtol 1e-5: auto against eager torch L-BFGS
        for name in names:
            for m in (method, "lbfgs"):
                out.append((f"f/{name}/{m}", [f"experiment=thesis/{name}"], m))
    return out


def run_case(overrides, method, gtol, time_limit=None, certify=True, tree=None) -> dict:
    """One case in a fresh process; ``tree``: a checkout whose ``torchbundle`` it imports instead."""
    spec = json.dumps(dict(overrides=overrides, method=method, gtol=gtol, time_limit=time_limit, certify=certify))
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    p = subprocess.run([sys.executable, "-c", ONE, spec], capture_output=True, text=True, env=env,
                       cwd=tree)  # python -c puts the working folder first on sys.path
    if p.returncode != 0:
        return dict(error=p.stderr[-2000:], returncode=p.returncode)
    return json.loads(p.stdout.strip().splitlines()[-1])


def fit(xs, ys) -> float:
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def plot(rows: dict, path: pathlib.Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fits = {}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for fam, marker in (("n", "o"), ("w", "s"), ("hex", "^")):
        # memory: the solve's own, above the process's resident memory before it (where recorded)
        pts = sorted((r["N"], r["wall_s"], r["peak_memory_gb"] - (r.get("baseline_gb") or 0.0), r["status"])
                     for k, r in rows.items() if k.startswith(fam + "/") and "N" in r)
        if not pts:
            continue
        N = [p[0] for p in pts]
        label = {"n": "fig8_3, n = ", "w": "axisymmetric, n = 12, F = ", "hex": "hexagonal fascicle, F = "}[fam]
        label += ", ".join(str(k.split("=")[-1] if fam == "n" else r["F"]) for k, r in sorted(
            ((k, r) for k, r in rows.items() if k.startswith(fam + "/") and "N" in r), key=lambda kr: kr[1]["N"]))
        for ax, j, what in ((axes[0], 1, "time"), (axes[1], 2, "memory")):
            ys = [p[j] for p in pts]
            ax.loglog(N, ys, marker=marker, label=label)
            for x, y, p in zip(N, ys, pts):
                if p[3] != "converged":
                    ax.plot([x], [y], marker="x", color="red", ms=10)
            sel = [(x, y) for x, y in zip(N, ys) if x >= (N[1] if fam == "n" and len(N) > 2 else N[0])]
            if len({x for x, _ in sel}) > 1:
                fits[f"{fam}_{what}"] = round(fit(*zip(*sel)), 2)
    axes[0].set_title("solve + certificate wall time"), axes[0].set_ylabel("s")
    axes[1].set_title("peak memory of the solve, above the process's before it", fontsize=10), axes[1].set_ylabel("GiB")
    for ax in axes:
        if not ax.lines:
            continue
        lo, hi = ax.get_xlim()
        y0 = ax.get_ylim()[0]
        ax.loglog([lo, hi], [y0 * 1.5, y0 * 1.5 * hi / lo], "k:", lw=0.8, label="slope 1 (linear in N)")
        ax.set_xlabel("unknowns N"), ax.grid(True, which="both", alpha=0.3), ax.legend(fontsize=8)
        ax.xaxis.set_minor_formatter(NullFormatter())  # the minor labels overlap on decades this short
    fig.suptitle("newton_krylov, certified, 1 thread (red x: not a certified minimum); fitted exponents "
                 + ", ".join(f"{k} {v}" for k, v in fits.items()), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return fits


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["n", "w", "hex", "t", "f"])
    ap.add_argument("--method", default="auto")
    ap.add_argument("--old", default="auto@old", help="the thesis scenes' comparison: a method, or auto@old "
                    "for auto as --old-tree has it")
    ap.add_argument("--old-tree", default=None, help="a checkout of the commit before issue 21 (git worktree add "
                    "--detach ../old 6a513e0), for --old auto@old")
    ap.add_argument("--hex-time-limit", type=float, default=900.0, help="the fascicle's time limit, s (the target: "
                    "15 minutes)")
    ap.add_argument("--gtol", type=float, default=1e-7)
    ap.add_argument("--quick", action="store_true", help="the smallest case of each family (a smoke test)")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    rows = json.loads(out.read_text()) if out.exists() else {}
    for key, overrides, method in cases(args.cases, args.quick, args.method, args.old):
        if key in rows and "error" not in rows[key]:
            continue
        gtol = {"t": 1e-8, "f": 1e-5}.get(key.split("/")[0], args.gtol)
        old_tree = method.endswith("@old")
        if old_tree and not args.old_tree:
            raise SystemExit("--old auto@old needs --old-tree (a checkout of the commit before issue 21)")
        run_method = method.split("@")[0]
        rows[key] = dict(run_case(overrides, run_method, gtol,
                                  time_limit=args.hex_time_limit if key.startswith("hex/") else None,
                                  certify=not (key.startswith("f/") and run_method == "lbfgs"),
                                  tree=args.old_tree if old_tree else None),
                         overrides=overrides, method=method, gtol=gtol)
        print(key, json.dumps({k: rows[key].get(k) for k in ("N", "wall_s", "status", "peak_memory_gb", "error")}),
              flush=True)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps(rows, indent=1))
        tmp.replace(out)
    fits = plot(rows, out.with_suffix(".png"))
    print("exponents", json.dumps(fits))


if __name__ == "__main__":
    main()
