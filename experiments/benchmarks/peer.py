"""Task 6: a pinned column at 1.1·P_cr, solved by torchbundle (L-BFGS on the
discrete elastica) and by PyElastica (a Cosserat rod relaxed by damped
explicit dynamics), each to 1% of the elliptic-integral end shortening.

PyElastica is an optional benchmark dependency:

    pip install -e ".[bench]"        # or: pip install pyelastica
    python experiments/benchmarks/peer.py [--quick]
"""
from __future__ import annotations

import argparse
import math
import time

import common  # noqa: F401  (threads first)
import numpy as np
import scipy.optimize
import torch
from scipy.special import ellipe, ellipk

import torchbundle as tb
from common import save, table

RATIO = 1.1  # P / P_cr


def elastica_shortening(ratio: float) -> float:
    """Pinned elastica: P/P_cr = 4K(k)²/π², Δ/L = 2(1 - E(k)/K(k)), m = k²."""
    m = scipy.optimize.brentq(lambda m: 4 * ellipk(m) ** 2 / math.pi ** 2 - ratio, 1e-12, 0.999)
    return 2 * (1 - ellipe(m) / ellipk(m))


def torchbundle_column(n: int, gtol: float = 1e-5, seed: int = 0, method: str = "scipy", B=1.0, L=1.0,
                       c3=1e4, compiled: bool = False, history_size: int = 10) -> dict:
    """One filament, pinned at both ends (node 0 fixed, end node held on the axis
    by the Pinned penalty), axial load 1.1·π²B/L²."""
    t0 = time.perf_counter()
    model = tb.Model(tb.CartesianLattice(1, 1, n, L), [tb.Bending(B, B), tb.AxialLoad(RATIO * math.pi ** 2 * B / L ** 2)],
                     boundary=tb.Pinned(c3))
    if compiled:
        tb.compile(model)
    res = tb.minimize(model, model.initial_state(seed), method=method, gtol=gtol, history_size=history_size)
    wall = time.perf_counter() - t0
    short = (L - float(model.positions(res.q)[0, -1, 0])) / L
    exact = elastica_shortening(RATIO)
    name = f"torchbundle {method}" + (" compiled" if compiled else "") + (f" m={history_size}" if history_size != 10 else "")
    return dict(solver=name, n=n, wall_s=wall, shortening=short, exact=exact, history_size=history_size,
                rel_error=abs(short / exact - 1), converged=bool(res.converged), evaluations=res.evaluations)


def seed_spread(n: int, history_size: int, seeds=range(10)) -> dict:
    """The compiled solve from 10 random starts: median wall time, evaluations,
    and how many ended within 1% (the straight column is a saddle that
    L-BFGS can stop at; none did in the runs reported)."""
    runs = [torchbundle_column(n, seed=s, compiled=True, history_size=history_size) for s in seeds]
    walls = sorted(r["wall_s"] for r in runs)
    evals = sorted(r["evaluations"] for r in runs)
    return dict(n=n, history_size=history_size, seeds=len(runs), median_wall_s=walls[len(walls) // 2],
                median_evaluations=evals[len(evals) // 2], min_evaluations=evals[0], max_evaluations=evals[-1],
                within_1pct=sum(r["rel_error"] <= 0.01 for r in runs))


def pyelastica_column(n_elements: int, tol: float = 0.01, max_steps: int = 600_000, check_every: int = 1000,
                      dt_factor: float = 0.4, v0: float = 0.1, damping: float = 0.3) -> dict:
    """A PyElastica Cosserat rod (B = EI = 1, L = 1, slender so that its axial
    and shear strains are small), start pinned, end free to slide along x,
    end force -1.1·P_cr ê_x, relaxed by analytical linear damping. Stops once
    the end shortening is within ``tol`` of the elastica at two checks in a row."""
    import elastica as ea

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    class PinnedColumn(ea.ConstraintBase):
        """Node 0 fixed in position, the last node held on the x-axis; directors free (pins)."""

        def constrain_values(self, system, time):
            system.position_collection[:, 0] = 0.0
            system.position_collection[1:, -1] = 0.0

        def constrain_rates(self, system, time):
            system.velocity_collection[:, 0] = 0.0
            system.velocity_collection[1:, -1] = 0.0

    L, B, radius, density = 1.0, 1.0, 0.01, 1000.0
    inertia = math.pi * radius ** 4 / 4
    E = B / inertia
    dl = L / n_elements
    # Explicit stability is set by the axial wave speed sqrt(E/rho): dt ~ dl/c.
    dt = dt_factor * dl / math.sqrt(E / density)
    t_build = time.perf_counter()
    sim = Sim()
    rod = ea.CosseratRod.straight_rod(n_elements, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), L, radius,
                                      density, youngs_modulus=E, shear_modulus=E / (2 * 1.5))
    # A small sinusoidal imperfection starts the buckling.
    s = np.linspace(0, L, n_elements + 1)
    rod.velocity_collection[1] = v0 * np.sin(math.pi * s / L)
    sim.append(rod)
    sim.constrain(rod).using(PinnedColumn, constrained_position_idx=(0, -1))
    p_cr = math.pi ** 2 * B / L ** 2
    sim.add_forcing_to(rod).using(ea.EndpointForces, np.zeros(3), np.array([-RATIO * p_cr, 0.0, 0.0]),
                                  ramp_up_time=1e-3)
    # Damping of the order of the slowest (bending) mode's frequency.
    mass_per_length = density * math.pi * radius ** 2
    omega = (math.pi / L) ** 2 * math.sqrt(B / mass_per_length)
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=damping * omega, time_step=dt)
    sim.finalize()
    stepper = ea.PositionVerlet()
    exact = elastica_shortening(RATIO)
    t0 = time.perf_counter()
    t_sim, steps, inside, err, short = 0.0, 0, 0, math.inf, 0.0
    while steps < max_steps:
        for _ in range(check_every):
            t_sim = stepper.step(sim, t_sim, dt)
        steps += check_every
        short = (L - (rod.position_collection[0, -1] - rod.position_collection[0, 0])) / L
        err = abs(short / exact - 1)
        if not math.isfinite(err):
            break
        inside = inside + 1 if err <= tol else 0
        if inside >= 2:
            break
    wall = time.perf_counter() - t0
    return dict(solver="PyElastica", n=n_elements, wall_s=wall, setup_s=t0 - t_build, steps=steps, dt=dt,
                shortening=short, exact=exact, rel_error=err, converged=bool(inside >= 2),
                us_per_step=wall / max(steps, 1) * 1e6)


def main(quick: bool = False) -> dict:
    rows, spread = [], []
    n_list = [64] if quick else [64, 128]  # n = 32 misses 1% by discretisation (1.02e-2)
    for n in n_list:
        try:
            import elastica  # noqa: F401
            # numba compiles PyElastica's kernels on first use: a short run first, not timed
            pyelastica_column(n, max_steps=2000, check_every=1000)
            pe = pyelastica_column(n, max_steps=60_000 if quick else 600_000)
        except ImportError:
            pe = dict(solver="PyElastica", n=n, wall_s=float("nan"), rel_error=float("nan"), converged=False,
                      note="pyelastica not installed: pip install -e '.[bench]'")
        torchbundle_column(n)  # torch's one-off start-up, not timed (as numba's above)
        ours = torchbundle_column(n)
        first = torchbundle_column(n, compiled=True)  # includes compiling (or loading it from the cache)
        ours_c = torchbundle_column(n, compiled=True)
        ours_c["first_call_wall_s"] = first["wall_s"]
        # A longer L-BFGS memory: fewer evaluations on this ill-conditioned (C3 = 1e4) column
        ours_m = torchbundle_column(n, compiled=True, history_size=20)
        for r in (pe, ours, ours_c, ours_m):
            r["speedup_vs_pyelastica"] = pe["wall_s"] / r["wall_s"]
            rows.append(r)
        for m in (10, 20):
            sp = seed_spread(n, m, range(3) if quick else range(10))
            sp["median_speedup_vs_pyelastica"] = pe["wall_s"] / sp["median_wall_s"]
            spread.append(sp)
    out = dict(rows=rows, ratio=RATIO, seed_spread=spread)
    save("peer", out)
    print(f"## Pinned column at {RATIO}·P_cr: wall time to 1% of the elastica's end shortening")
    print(table(rows, ["solver", "n", "wall_s", "rel_error", "converged", "steps", "evaluations",
                       "speedup_vs_pyelastica", "first_call_wall_s"],
                {"wall_s": ".3f", "rel_error": ".2e", "speedup_vs_pyelastica": ".1f", "first_call_wall_s": ".1f"}))
    print("(PyElastica: numba kernels warmed up first; torchbundle compiled: graph warmed up first, "
          "first_call_wall_s includes compiling; m: the L-BFGS memory, default 10)")
    print("\n## torchbundle compiled from random starts (seeds 0-9)")
    print(table(spread, ["n", "history_size", "seeds", "median_wall_s", "median_evaluations", "min_evaluations",
                         "max_evaluations", "within_1pct", "median_speedup_vs_pyelastica"],
                {"median_wall_s": ".3f", "median_speedup_vs_pyelastica": ".1f"}))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
