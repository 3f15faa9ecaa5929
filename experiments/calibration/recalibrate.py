"""Recalibration search in the mesh-free physics (issue 13 item 5, second half).

Searches the per-length coefficients ``k`` (straight coupling, with ``k_diag = KD_RATIO * k``)
and ``c1`` (non-overlap), ``c2``, and the bundle length ``L`` of each lattice, with the achiral
cut, per-length scaling and the O(1/n²) joint clamp at both ends plus ``Pinned(c3)`` at the far
end (the command line's ``bc=clamped_clamped bc.clamp=joint``). Bending ``B_int = 0.01``,
``B_ext = 0.1`` and the axial loads are the thesis's. The distributed loads are the thesis's
per-node values converted as in ``remeasure.py``: ``N_p, N_y, N_z`` times ``n0 / L`` (n0 = 12, the
same total force on the bundle at every L).

One batch is one lattice (kind, L, n) and one material set, every (scene, seed) its own element
(``tb.minimize(method="batched", gtol=1e-5)``, certified element by element). Each row is labelled
by ``tb.analysis.classify`` and tested against the thesis's behaviour (``remeasure.BEHAVIOUR``).

    OMP_NUM_THREADS=1 python experiments/calibration/recalibrate.py axisymmetric --seeds 0 1
    OMP_NUM_THREADS=1 python experiments/calibration/recalibrate.py cartesian --seeds 0 1
    python experiments/calibration/recalibrate.py --score          # the ranking of every set

(the two lattices can run side by side, one core each, into separate files: ``--out
results/recalibrate_cart.json``; ``--score`` reads every ``results/recalibrate*.json``).

Resumable: a (kind, L, n, material, scene, seed) already in ``results/recalibrate.json`` is skipped.
"""
from __future__ import annotations

import argparse
import collections
import importlib.util
import itertools
import json
import pathlib
import time

import torch

import torchbundle as tb

HERE = pathlib.Path(__file__).resolve().parent
RESULTS = HERE / "results" / "recalibrate.json"
N0 = tb.defaults.THESIS_N
KD_RATIO = 0.2
B_INT, B_EXT, C3 = 0.01, 0.1, 100.0

_spec = importlib.util.spec_from_file_location("remeasure", HERE / "remeasure.py")
RM = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(RM)

# the thesis's loads, per node (conf/experiment/thesis/); onset: 8.7's bundle at N_p = 0.2
AXI = {"fig8_1_pinched": dict(nx=0.1, np=0.2), "fig8_3_torsional": dict(nx=0.4, np=0.1),
       "fig8_4_torsional": dict(nx=0.5, np=0.1), "fig8_5_torsional": dict(nx=0.6, np=0.1),
       "fig8_6_breakthrough": dict(nx=0.6, np=0.0), "fig8_7_breakthrough": dict(nx=0.7, np=0.1),
       "np02_nx0.60": dict(nx=0.6, np=0.2), "np02_nx0.65": dict(nx=0.65, np=0.2)}
CART = {"fig6_1_pinched": dict(nx=0.0, ny=0.0625, nz=0.0625),
        "fig6_5_breakthrough": dict(nx=0.5, ny=0.00625, nz=0.00625),
        "fig6_6_breakthrough": dict(nx=0.5625, ny=0.00625, nz=0.00625)}
CART_LONG = {"fig6_4_internal": dict(nx=0.1875, ny=0.00625, nz=0.00625)}  # its own L = 3.2
GRID = dict(k=[0.3, 0.6, 1.2, 2.4], c1=[5e-3, 1.5e-2, 4.5e-2], c2=[4.0])
LENGTHS = {"axisymmetric": [1.15, 1.25], "cartesian": [1.9, 2.15]}


def build(kind: str, L: float, n: int, rows: list[dict]):
    """One batched model: element i has the coefficients and loads of ``rows[i]``."""
    col = lambda key: torch.tensor([float(r.get(key, 0.0)) for r in rows], dtype=torch.float64)  # noqa: E731
    lat = tb.AxisymmetricLattice(5, 15, n, L) if kind == "axisymmetric" else tb.CartesianLattice(5, 5, n, L)
    terms = [tb.Bending(B_INT, B_EXT), tb.Springs(col("k"), col("k_diag")), tb.NonOverlap(col("c1"), col("c2")),
             tb.AxialLoad(col("nx"))]
    if kind == "axisymmetric":
        terms.append(tb.RadialPinchLoad(col("np")))
    else:
        terms.append(tb.PinchLoad(col("ny"), col("nz")))
    return tb.Model(lat, terms, boundary=[tb.ClampedJoint(), tb.Pinned(C3)])


def key(r):
    return (r["kind"], r["L"], r["n"], r["k"], r["c1"], r["c2"], r["scene"], r["seed"])


def load():
    return json.loads(RESULTS.read_text()) if RESULTS.exists() else []


def save(rows):
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text("[\n" + ",\n".join(json.dumps(r) for r in rows) + "\n]\n")
    tmp.replace(RESULTS)


def batches(kind, lengths, grid, long_lengths=(3.2,)):
    groups = [(L, AXI) for L in lengths] if kind == "axisymmetric" else \
        [(L, CART) for L in lengths] + [(L, CART_LONG) for L in long_lengths]
    for (L, scenes), (k, c1, c2) in itertools.product(groups, itertools.product(grid["k"], grid["c1"], grid["c2"])):
        yield L, scenes, dict(k=k, k_diag=KD_RATIO * k, c1=c1, c2=c2)


def run(args):
    rows = load()
    done = {key(r) for r in rows}
    lengths = args.length or LENGTHS[args.kind]
    grid = dict(GRID, **{k: getattr(args, k) for k in ("k", "c1", "c2") if getattr(args, k)})
    for L, scenes, mat in batches(args.kind, lengths, grid, args.long_length):
        todo = [dict(mat, kind=args.kind, L=L, n=args.n, scene=s, seed=seed, nx=ld["nx"],
                     **{p: ld.get(p, 0.0) * N0 / L for p in ("np", "ny", "nz")})
                for s, ld in scenes.items() for seed in args.seeds]
        todo = [r for r in todo if key(r) not in done]
        if not todo:
            continue
        model = build(args.kind, L, args.n, todo)
        t0 = time.perf_counter()
        res = tb.minimize(model, model.initial_state([r["seed"] for r in todo], amplitude=0.05), method="batched",
                          gtol=1e-5, max_iter=100000, time_limit=args.time_limit)
        wall = time.perf_counter() - t0
        with torch.no_grad():
            x = model.positions(res.q)
        clsf = tb.analysis.classify(model, res.q)
        out = []
        for i, r in enumerate(todo):
            one = RM.measure_rows(model, x[i:i + 1], _Pick(clsf, i), _Pick(res, i), [r["seed"]],
                                  dict(r, wall_s=wall / len(todo)))[0]
            out.append(one)
        rows += out
        save(rows)
        ok = sum(_shows(r) for r in out)
        print(f"{args.kind} L={L} n={args.n} k={mat['k']} c1={mat['c1']} c2={mat['c2']}: "
              f"{len(out)} solves in {wall:.0f} s, shows {ok}/{len(out)}, status "
              f"{dict(collections.Counter(r['status'] for r in out))}, "
              f"labels {dict(collections.Counter(r['scene'][:6] + ':' + r['label'][:5] for r in out))}", flush=True)


class _Pick:
    """Element ``i`` of a batched Result or Classification, as a batch of one."""

    def __init__(self, obj, i):
        self._o, self._i = obj, i

    def __getattr__(self, name):
        v = getattr(self._o, name)
        if v is None:
            return None
        if isinstance(v, list):
            return [v[self._i]]
        if torch.is_tensor(v) and v.ndim:
            return v.reshape(-1)[self._i:self._i + 1]
        return v


def _shows(r) -> bool:
    _, test = RM.BEHAVIOUR[r["scene"]]
    return bool(test(r))


def score(args):
    """Per material set and lengths: the seeds showing the thesis's behaviour, scene by scene."""
    files = [RESULTS] if RESULTS != HERE / "results" / "recalibrate.json" else sorted(RESULTS.parent.glob("recalibrate*.json"))
    rows = [r for f in files for r in json.loads(f.read_text()) if r["n"] == args.n]
    by = collections.defaultdict(lambda: collections.defaultdict(list))
    for r in rows:
        by[(r["k"], r["c1"], r["c2"])][(r["kind"], r["L"], r["scene"])].append(
            _shows(r) and r["status"] == "converged" and r["stable"] is not False)
    table = []
    for mat, cells in by.items():
        for La in sorted({L for (kd, L, _) in cells if kd == "axisymmetric"}) or [None]:
            for Lc in sorted({L for (kd, L, s) in cells if kd == "cartesian" and s not in CART_LONG}) or [None]:
                pick = {s: v for (kd, L, s), v in cells.items() if (kd == "axisymmetric" and L == La)
                        or (kd == "cartesian" and L in (Lc, args.long))}
                frac = {s: sum(v) / len(v) for s, v in pick.items()}
                table.append((sum(frac.values()), mat, La, Lc, frac))
    table.sort(key=lambda t: -t[0])
    scenes = list(AXI) + list(CART) + list(CART_LONG)
    print("| score | k | c1 | c2 | L axi | L cart | " + " | ".join(s.replace("_breakthrough", "").replace(
        "_torsional", "").replace("_pinched", "").replace("_internal", "") for s in scenes) + " |")
    print("| " + " | ".join("---" for _ in range(6 + len(scenes))) + " |")
    for tot, (k, c1, c2), La, Lc, frac in table[:args.top]:
        print(f"| {tot:.2f} | {k} | {c1} | {c2} | {La} | {Lc} | "
              + " | ".join("" if s not in frac else f"{frac[s]:.2f}" for s in scenes) + " |")


def main():
    global RESULTS
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", nargs="?", choices=["axisymmetric", "cartesian"])
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--length", type=float, nargs="+")
    ap.add_argument("--long-length", type=float, nargs="+", default=[3.2],
                    help="the lengths of 6.4's longer Cartesian bundle (the thesis scene's own L)")
    ap.add_argument("--k", type=float, nargs="+")
    ap.add_argument("--c1", type=float, nargs="+")
    ap.add_argument("--c2", type=float, nargs="+")
    ap.add_argument("--time-limit", type=float, default=900.0, help="seconds per batch")
    ap.add_argument("--out", default=None, help="the result file (default results/recalibrate.json)")
    ap.add_argument("--score", action="store_true")
    ap.add_argument("--top", type=int, default=20)
    ap.add_argument("--long", type=float, default=3.2, help="--score: 6.4's length to rank with")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.out:
        RESULTS = pathlib.Path(args.out)
    if args.score:
        return score(args)
    if args.kind is None:
        ap.error("give a lattice kind, or --score")
    run(args)


if __name__ == "__main__":
    main()
