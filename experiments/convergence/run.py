"""Convergence in n of three thesis scenes at the command line's per-length defaults (issue 13 item 4).

Each scene is composed through the command line's config (``experiment=thesis/<scene>``: the
calibrated per-length coefficients, the achiral cut and the joint clamp, docs/calibration.md), and
only ``lattice.n`` changes, so the coefficients are fixed while n is refined. Every seed is solved
by the certified ``tb.minimize(method="auto")`` to ``--gtol`` (default 1e-7) from the command line's
start (``model.initial_state(seed, solver.amplitude)``); the row records its status (a certified
minimum, a saddle, or not converged) and lowest Hessian eigenvalue.

    OMP_NUM_THREADS=1 python experiments/convergence/run.py [--ns 12 24 48 96] [--seeds 0 1 2] \
        [--scenes fig6_1_pinched fig8_3_torsional fig6_5_breakthrough]

writes experiments/convergence/results.json (resumable: a (scene, n, seed) already there is skipped);
plot.py draws docs/convergence.png and prints the table and the observed orders.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import time

import torch
from hydra import compose, initialize_config_dir

import torchbundle as tb
from torchbundle.app import cli

HERE = pathlib.Path(__file__).parent
SCENES = ["fig6_1_pinched", "fig8_3_torsional", "fig6_5_breakthrough"]


def build(scene: str, n: int):
    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[f"experiment=thesis/{scene}", f"lattice.n={n}", "render=off"])
    return cli.build_model(cfg), cfg


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ns", type=int, nargs="+", default=[12, 24, 48, 96])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--gtol", type=float, default=1e-7)
    ap.add_argument("--time", type=float, default=None, help="time limit per solve, s (none by default)")
    ap.add_argument("--scenes", nargs="+", default=SCENES)
    ap.add_argument("--out", default=str(HERE / "results.json"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = pathlib.Path(args.out)
    rows = json.loads(out.read_text()) if out.exists() else []
    done = {(r["scene"], r["n"], r["seed"]) for r in rows}
    for name in args.scenes:
        for n in args.ns:
            model, cfg = build(name, n)
            for s in args.seeds:
                if (name, n, s) in done:
                    continue
                t = time.perf_counter()
                res = tb.minimize(model, model.initial_state(s, float(cfg.solver.amplitude)), method="auto",
                                  gtol=args.gtol, max_iter=100000, time_limit=args.time)
                wall = time.perf_counter() - t
                cls = tb.analysis.classify(model, res.q)
                m = cls.measures[0] if isinstance(cls.measures, list) else cls.measures
                alternating = cls.alternating[0] if isinstance(cls.alternating, list) else cls.alternating
                terms = {k: float(v) for k, v in model.energies(res.q).items()}
                rows.append(dict(scene=name, n=n, seed=s, label=cls.label, alternating=bool(alternating),
                                 status=res.status, converged=res.status == "converged",
                                 stable=None if res.stable is None else bool(res.stable),
                                 min_eigenvalue=None if res.min_eigenvalue is None else float(res.min_eigenvalue),
                                 grad_rms=float(res.grad_rms), wall_s=wall, energy=float(res.energy),
                                 energy_per_length=float(res.energy) / model.lattice.length,
                                 end_shortening=m["end_shortening_mean"], pinch_depth=m["pinch_depth_max"],
                                 ring_handedness=m["ring_handedness"], twist_mean=m["twist_mean"], terms=terms))
                print(json.dumps({k: v for k, v in rows[-1].items() if k != "terms"}), flush=True)
                tmp = out.with_suffix(".tmp")
                tmp.write_text(json.dumps(rows, indent=1))
                tmp.replace(out)


if __name__ == "__main__":
    main()
