"""Convergence in n of three thesis scenes at fixed per-length coefficients (issue 13 item 4).

Each scene's calibrated n = 12 coefficients (conf/config.yaml, conf/lattice/*.yaml and
conf/experiment/thesis/{fig6_1_pinched,fig8_3_torsional,fig8_6_breakthrough}.yaml) are converted
once to the per-length form (docs/model-physics.md §1-2: c1, N_p, N_y, N_z times 12/L; the springs
by thesis_equivalent at the lattice's radial/row spacing), then held fixed while n is refined.
Ends: the O(1/n²) joint clamp at both ends and Pinned(c3) at the far end (clamped-clamped).

    OMP_NUM_THREADS=1 python experiments/convergence/run.py [--ns 12 24 48] [--seeds 0 1] [--time 100]

writes experiments/convergence/results.json; plot.py draws docs/convergence.png from it.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import time

import torch

import torchbundle as tb
from torchbundle.energy.springs import thesis_equivalent

HERE = pathlib.Path(__file__).parent
N0 = 12  # the calibration's n


def scene(name: str, n: int):
    mat = dict(b_int=0.01, b_ext=0.1, k=0.07, c1=1e-3, c2=4.0, c3=100.0)
    if name == "fig6_1_pinched":
        L, d0 = 2.5, 0.25
        lat = tb.CartesianLattice(5, 5, n, L)
        loads = [tb.PinchLoad(0.0625 * N0 / L, 0.0625 * N0 / L)]
    else:
        L, d0 = 1.4, 0.2
        lat = tb.AxisymmetricLattice(5, 15, n, L)
        nx, np_ = {"fig8_3_torsional": (0.4, 0.1), "fig8_6_breakthrough": (0.6, 0.0)}[name]
        loads = [tb.AxialLoad(nx)] + ([tb.RadialPinchLoad(np_ * N0 / L)] if np_ else [])
    k, kd = thesis_equivalent(mat["k"], mat["k"], d0, L / N0)
    terms = [tb.Bending(mat["b_int"], mat["b_ext"]), tb.Springs(k, kd), tb.NonOverlap(mat["c1"] * N0 / L, mat["c2"])]
    return tb.Model(lat, terms + loads, boundary=[tb.ClampedJoint(), tb.Pinned(mat["c3"])]), dict(k=k, k_diag=kd)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ns", type=int, nargs="+", default=[12, 24, 48])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--time", type=float, default=100.0, help="time limit per batched solve, s")
    ap.add_argument("--scenes", nargs="+", default=["fig6_1_pinched", "fig8_3_torsional", "fig8_6_breakthrough"])
    ap.add_argument("--out", default=str(HERE / "results.json"))
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    rows = json.loads(out.read_text()) if out.exists() else []
    done = {(r["scene"], r["n"], r["seed"]) for r in rows}
    for name in args.scenes:
        for n in args.ns:
            seeds = [s for s in args.seeds if (name, n, s) not in done]
            if not seeds:
                continue
            model, springs = scene(name, n)
            t = time.time()
            res = tb.minimize(model, model.initial_state(seeds), method="batched", gtol=1e-5,
                              time_limit=args.time, max_iter=100000)
            wall = time.time() - t
            cls = tb.analysis.classify(model, res.q)
            terms = {k: [float(x) for x in v.reshape(-1)] for k, v in model.energies(res.q).items()}
            for i, s in enumerate(seeds):
                m = cls.measures[i]
                rows.append(dict(scene=name, n=n, seed=s, label=cls.labels[i], alternating=cls.alternating[i],
                                 converged=bool(res.converged[i]), grad_rms=float(res.grad_rms[i]),
                                 iterations=int(res.iterations[i]), wall_s=wall,
                                 energy=float(res.energy[i]), energy_per_length=float(res.energy[i]) / model.lattice.length,
                                 end_shortening=m["end_shortening_mean"], pinch_depth=m["pinch_depth_max"],
                                 ring_handedness=m["ring_handedness"], twist_mean=m["twist_mean"], springs=springs,
                                 terms={k: v[i] for k, v in terms.items()}))
                print(json.dumps(rows[-1]), flush=True)
            out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
