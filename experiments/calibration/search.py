"""Calibration search for the default parameters (docs/model.md §7).

Sweeps material/lattice parameter sets against the thesis's scenario loads
(Figures 6.1-6.12, 8.1-8.7) with the batched L-BFGS: one lattice (L, n, size)
a batch, every scene its own coefficients (loads, K, C3, ...) and seed. Each
scene is measured with ``measures.py`` and written to ``results/<phase>.json``.

Usage (one torch thread; each phase takes seconds to minutes)::

    export OMP_NUM_THREADS=1
    python experiments/calibration/search.py axisymmetric --length 1.4 1.6 --k 0.05 0.07 --tag s2
    python experiments/calibration/search.py cartesian --length 2.4 2.8 3.2 3.6 --k 0.07 --tag s2
    python experiments/calibration/search.py rotation --length 2.4 --k 0.07 --tag s1
    python experiments/calibration/search.py rotation_k --tag s1
    python experiments/calibration/search.py final --seeds 0 1 2 3 4 5 --max-iter 6000 --time-limit 500

(the commands behind ``results/``; README.md lists every sweep that ran).
``--quick`` shrinks the sweep (for a smoke test).
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import torch

import torchbundle as tb

sys.path.insert(0, str(Path(__file__).resolve().parent))
import measures  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"

# The thesis's scenario loads (issue 3 / docs/model.md §7); they are not searched.
AXI_SCENARIOS = {
    "fig8_1_pinched": dict(nx=0.1, np=0.2),
    "fig8_3_torsional": dict(nx=0.4, np=0.1),
    "fig8_4_torsional": dict(nx=0.5, np=0.1),
    "fig8_5_torsional": dict(nx=0.6, np=0.1),
    "fig8_6_breakthrough": dict(nx=0.6, np=0.0),
    "fig8_7_breakthrough": dict(nx=0.7, np=0.1),
}
CART_SCENARIOS = {
    "fig6_1_pinched": dict(nx=0.0, ny=0.0625, nz=0.0625),
    "fig6_4_internal": dict(nx=0.1875, ny=0.00625, nz=0.00625),
    "fig6_5_breakthrough": dict(nx=0.5, ny=0.00625, nz=0.00625),
    "fig6_6_breakthrough": dict(nx=0.5625, ny=0.00625, nz=0.00625),
}
ROT_SCENARIOS = {
    "fig6_7_rotation": dict(nrot=0.00625),
    "fig6_8_rotation": dict(nrot=0.0125),
    "fig6_9_rotation": dict(nrot=0.01875),
    "fig6_11_divergence": dict(nrot=0.025, k=1e-4),
    "fig6_12_stiff_springs": dict(nrot=0.025, k=1e-3),
}


def solve_batch(lattice, scenes: list[dict], *, bc: str, max_iter: int, time_limit: float | None,
                gtol: float = 1e-5):
    """Solve one batch of scenes on one lattice.

    ``scenes``: dicts with keys b_int, b_ext, k, c1, c2, c3, nx, ny, nz, np,
    nrot, seed. ``bc``: "clamped_pinned" (thesis 5.5, both penalties) or
    "clamped" (thesis 6.2, no pinned condition): the command line's names when
    these sweeps ran, kept because the result files are named by them; the
    options are now ``bc=clamped_clamped`` and ``bc=rotation`` (docs/cli.md).
    Returns the Result and the measures of each scene.
    """
    col = lambda key, default=0.0: torch.tensor([float(s.get(key, default)) for s in scenes],  # noqa: E731
                                                dtype=torch.float64)
    # the calibration was made in the thesis's per-node form with its cut (docs/model-physics.md)
    terms = [tb.Bending(col("b_int"), col("b_ext")), tb.Springs(col("k")),
             tb.NonOverlap(col("c1"), col("c2"), cut="thesis"), tb.AxialLoad(col("nx"))]
    if lattice.kind == "cartesian":
        terms.append(tb.PinchLoad(col("ny"), col("nz")))
        terms.append(tb.RotationLoad(col("nrot")))
    else:
        terms.append(tb.RadialPinchLoad(col("np")))
    boundary = [tb.Clamped(col("c3"))]
    if bc == "clamped_pinned":
        boundary.append(tb.Pinned(col("c3")))
    model = tb.Model(lattice, terms, boundary, scaling="thesis")
    q0 = model.initial_state([int(s["seed"]) for s in scenes])
    t0 = time.perf_counter()
    res = tb.minimize(model, q0, method="batched", gtol=gtol, max_iter=max_iter, time_limit=time_limit,
                      on_nonfinite="return")
    wall = time.perf_counter() - t0
    with torch.no_grad():
        x = model.positions(res.q)
    rows = measures.summary(x, lattice)
    for s, row in enumerate(rows):
        row["converged"] = bool(res.converged[s])
        row["grad_rms"] = float(res.grad_rms[s])
        row["iterations"] = int(res.iterations[s]) if res.iterations.ndim else int(res.iterations)
        row["energy"] = float(res.energy[s])
        row["label"] = measures.label(row, lattice.kind)
    return res, rows, wall


def make_lattice(kind: str, size, n: int, length: float):
    if kind == "axisymmetric":
        return tb.AxisymmetricLattice(size[0], size[1], n, length)
    return tb.CartesianLattice(size[0], size[1], n, length)


def sweep(name: str, kind: str, grid: dict, scenarios: dict, *, bc: str, size, max_iter: int,
          time_limit: float | None, seeds=(0,), fixed: dict):
    """Every combination of ``grid`` (lattice keys ``length``, ``n`` make their
    own batches) times every scenario and seed."""
    lattice_keys = [k for k in ("length", "n") if k in grid]
    other_keys = [k for k in grid if k not in lattice_keys]
    out = []
    t_all = time.perf_counter()
    for lat_vals in itertools.product(*(grid[k] for k in lattice_keys)):
        lat_par = dict(zip(lattice_keys, lat_vals))
        length, n = lat_par.get("length", fixed.get("length")), lat_par.get("n", fixed.get("n"))
        lattice = make_lattice(kind, size, int(n), float(length))
        scenes = []
        for vals in itertools.product(*(grid[k] for k in other_keys)):
            par = dict(fixed, **dict(zip(other_keys, vals)))
            for sname, loads in scenarios.items():
                for seed in seeds:
                    scenes.append(dict(par, **loads, seed=seed, scenario=sname, length=length, n=n))
        res, rows, wall = solve_batch(lattice, scenes, bc=bc, max_iter=max_iter, time_limit=time_limit)
        for sc, row in zip(scenes, rows):
            out.append({"params": sc, "measures": row})
        print(f"[{name}] L={length} n={n}: {len(scenes)} scenes in {wall:.0f} s, "
              f"{sum(r['converged'] for r in rows)} converged", flush=True)
        for sc, row in zip(scenes, rows):
            print(f"  {sc['scenario']:24s} K={sc['k']:.0e} C3={sc['c3']:g} seed={sc['seed']} -> {row['label']:12s} "
                  f"short={row['end_shortening']:.3f} pinch={row['pinch_depth']:.3f} "
                  f"out={row['boundary_outward']:.3f} int={row['interior_deflection']:.3f} "
                  f"rot={row['end_rotation']:.3f} spread={row['end_spread']:.3f} "
                  f"conv={row['converged']} g={row['grad_rms']:.1e}", flush=True)
    RESULTS.mkdir(exist_ok=True)
    payload = {"phase": name, "kind": kind, "bc": bc, "size": list(size), "grid": grid, "fixed": fixed,
               "max_iter": max_iter, "time_limit": time_limit, "seeds": list(seeds),
               "wall_s": time.perf_counter() - t_all, "torch_threads": torch.get_num_threads(),
               "results": out}
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(payload, indent=1))
    print(f"wrote {path}")
    return out


MATERIAL = dict(b_int=0.01, b_ext=0.1, c1=1e-3, c2=4.0)

# The default sweep of each phase (command-line options replace a grid axis).
PHASES = {
    "axisymmetric": dict(kind="axisymmetric", size=(5, 15), bc="clamped_pinned", n=12, scenarios=AXI_SCENARIOS,
                         grid=dict(length=[1.2, 1.6, 2.0], k=[0.01, 0.03, 0.1], c3=[100.0])),
    "cartesian": dict(kind="cartesian", size=(5, 5), bc="clamped_pinned", n=12, scenarios=CART_SCENARIOS,
                      grid=dict(length=[1.2, 1.6, 2.0], k=[0.01, 0.03, 0.1], c3=[100.0])),
    "rotation": dict(kind="cartesian", size=(5, 5), bc="clamped", n=12, scenarios=ROT_SCENARIOS,
                     grid=dict(length=[1.6], k=[1e-4], c3=[100.0])),
    # The spring stiffness needed against the end divergence at Nrot = 0.025.
    "rotation_k": dict(kind="cartesian", size=(5, 5), bc="clamped", n=12,
                       scenarios={"nrot_0.025": dict(nrot=0.025)},
                       grid=dict(length=[2.5], k=[1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 0.07], c3=[100.0])),
}


# The values this search chose: the 2026 per-node calibration (material=thesis_per_node,
# tb.defaults.THESIS_PER_NODE, its material and its lengths).
CHOSEN = {k: getattr(tb.defaults.THESIS_PER_NODE, k) for k in ("b_int", "b_ext", "k", "c1", "c2", "c3")}
_LENGTH = tb.defaults.THESIS_PER_NODE.lattice_length
CHOSEN_LATTICE = {"axisymmetric": dict(size=(5, 15), n=12, length=_LENGTH["axisymmetric"]),
                  "cartesian": dict(size=(5, 5), n=12, length=_LENGTH["cartesian"])}
# Scenario configs that override a lattice value (torchbundle/conf/experiment/thesis/).
SCENARIO_LATTICE = {"fig6_4_internal": dict(length=3.2)}


def final(seeds, max_iter, time_limit, tag=""):
    """Every scenario at the chosen defaults, over several seeds (the seed
    consistency of each behaviour, thesis 8.2.2's suggestion)."""
    groups = [("axisymmetric", AXI_SCENARIOS, "clamped_pinned"), ("cartesian", CART_SCENARIOS, "clamped_pinned"),
              ("cartesian", ROT_SCENARIOS, "clamped")]
    for kind, scenarios, bc in groups:
        lat = CHOSEN_LATTICE[kind]
        plain = {k: v for k, v in scenarios.items() if k not in SCENARIO_LATTICE}
        batches = [(plain, {})] + [({k: scenarios[k]}, SCENARIO_LATTICE[k]) for k in scenarios if k in SCENARIO_LATTICE]
        for scen, over in batches:
            if not scen:
                continue
            length = over.get("length", lat["length"])
            name = "final" + (f"_{tag}" if tag else "") + f"_{kind}_{bc}" + ("_" + "_".join(scen) if over else "")
            sweep(name, kind, dict(length=[length]), scen, bc=bc, size=lat["size"], max_iter=max_iter,
                  time_limit=time_limit, seeds=seeds, fixed=dict(CHOSEN, n=lat["n"]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("phase", choices=["axisymmetric", "cartesian", "rotation", "rotation_k", "final"])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--max-iter", type=int, default=3000)
    p.add_argument("--time-limit", type=float, default=None, help="seconds per batch")
    p.add_argument("--tag", default="")
    p.add_argument("--length", type=float, nargs="+", help="override the grid's lengths L")
    p.add_argument("--k", type=float, nargs="+", help="override the grid's spring stiffnesses K")
    p.add_argument("--c3", type=float, nargs="+", help="override the grid's C3")
    p.add_argument("--n", type=int, default=None, help="edges a filament")
    p.add_argument("--b-int", type=float, default=None)
    p.add_argument("--b-ext", type=float, default=None)
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--size", type=int, nargs=2, default=None, help="lattice l m")
    p.add_argument("--scenarios", nargs="+", default=None, help="only these scenarios of the phase")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    name = a.phase + (f"_{a.tag}" if a.tag else "")
    material = dict(MATERIAL)
    if a.b_int is not None:
        material["b_int"] = a.b_int
    if a.b_ext is not None:
        material["b_ext"] = a.b_ext
    if a.phase == "final":
        return final(a.seeds, a.max_iter, a.time_limit, tag=a.tag)
    spec = PHASES[a.phase]
    grid = dict(spec["grid"])
    for key in ("length", "k", "c3"):
        if getattr(a, key) is not None:
            grid[key] = getattr(a, key)
    if a.quick:
        grid = {key: v[:1] for key, v in grid.items()}
    fixed = dict(material, n=a.n or spec["n"], **spec.get("fixed", {}))
    size = tuple(a.size) if a.size else spec["size"]
    scenarios = spec["scenarios"]
    if a.scenarios:
        scenarios = {k: v for k, v in scenarios.items() if k in a.scenarios}
    sweep(name, spec["kind"], grid, scenarios, bc=spec["bc"], size=size, max_iter=a.max_iter,
          time_limit=a.time_limit, seeds=a.seeds, fixed=fixed)


if __name__ == "__main__":
    main()
