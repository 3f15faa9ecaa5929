"""Task 6: a pinned column at 1.1·P_cr, solved by torchbundle (L-BFGS on the
discrete elastica) and by PyElastica (a Cosserat rod relaxed by damped
explicit dynamics), each to 1% of the elliptic-integral end shortening.

Each side starts from the straight column with a small imperfection of one
of two kinds, and is compared with the other from the same kind: the first
buckling mode (PyElastica: a velocity kick of that shape; torchbundle: a
deflection of 1% of L in that shape), or random (PyElastica: random lateral
velocities; torchbundle: ``model.initial_state(seed)``, angles uniform in
±0.05). torchbundle is timed in its edge angles (docs/model.md §1) and in joint
coordinates (``tb.minimize(..., coordinates="joints")``).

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


def first_mode_start(n: int, amplitude: float = 0.01, L: float = 1.0) -> torch.Tensor:
    """The straight column with a first-mode imperfection, the shape of
    PyElastica's velocity kick: lateral deflection ``w = a L sin(π s/L)``, so
    the edge azimuths are ``θ = atan(a π cos(π s/L))`` at the edge midpoints."""
    s = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    q = torch.zeros(2, 1, n, dtype=torch.float64)
    q[0, 0] = torch.atan(amplitude * math.pi * torch.cos(math.pi * s))
    return q


def torchbundle_column(n: int, gtol: float = 1e-5, seed: int | str = 0, method: str = "scipy", B=1.0, L=1.0,
                       c3=1e4, compiled: bool = False, history_size: int = 10, coordinates: str = "edges",
                       certify: bool = False) -> dict:
    """One filament, pinned at both ends (node 0 fixed, end node held on the axis
    by the Pinned penalty), axial load 1.1·π²B/L², from a random start
    (``seed`` an int) or from the first-mode imperfection (``seed="mode"``).
    ``certify=False`` for the L-BFGS rows, as they were measured before
    results carried a certificate; ``method="auto"`` rows certify, as a user
    gets them."""
    t0 = time.perf_counter()
    model = tb.Model(tb.CartesianLattice(1, 1, n, L), [tb.Bending(B, B), tb.AxialLoad(RATIO * math.pi ** 2 * B / L ** 2)],
                     boundary=tb.Pinned(c3))
    if compiled:
        tb.compile(model)
    q0 = first_mode_start(n, L=L) if seed == "mode" else model.initial_state(seed)
    res = tb.minimize(model, q0, method=method, gtol=gtol, history_size=history_size, coordinates=coordinates,
                      certify=certify)
    wall = time.perf_counter() - t0
    end = model.positions(res.q)[0, -1]
    short = (L - float(end[0])) / L
    exact = elastica_shortening(RATIO)
    name = (f"torchbundle {method}" + (" certified" if certify else "") + (" compiled" if compiled else "") + (" joints" if coordinates == "joints" else "")
            + (f" m={history_size}" if history_size != 10 else ""))
    return dict(solver=name, n=n, wall_s=wall, shortening=short, exact=exact, history_size=history_size, c3=c3,
                coordinates=coordinates, start="mode" if seed == "mode" else "random",
                rel_error=abs(short / exact - 1), end_offset=float(end[1:].norm()) / L,
                converged=bool(res.converged), evaluations=res.evaluations, status=res.status)


def seed_spread(n: int, history_size: int, seeds=range(10), coordinates: str = "edges", c3: float = 1e4,
                compiled: bool = True, method: str = "scipy") -> dict:
    """The solve from each of ``seeds`` (ints: random starts; ``"mode"``: the
    first-mode start, repeated): median wall time, evaluations, and how many
    ended within 1% (the straight column is a saddle that L-BFGS can stop at)."""
    runs = [torchbundle_column(n, seed=s, compiled=compiled, history_size=history_size, coordinates=coordinates, c3=c3,
                               method=method, certify=method == "auto")
            for s in seeds]
    walls = sorted(r["wall_s"] for r in runs)
    evals = sorted(r["evaluations"] for r in runs)
    return dict(n=n, method=method, history_size=history_size, coordinates=coordinates, c3=c3, compiled=compiled,
                seeds=len(runs), certified=sum(r["status"] == "converged" for r in runs) if method == "auto" else None,
                median_wall_s=walls[len(walls) // 2], median_evaluations=evals[len(evals) // 2],
                min_evaluations=evals[0], max_evaluations=evals[-1],
                within_1pct=sum(r["rel_error"] <= 0.01 for r in runs),
                max_end_offset=max(r["end_offset"] for r in runs))


def pyelastica_column(n_elements: int, tol: float = 0.01, max_steps: int = 600_000, check_every: int = 1000,
                      dt_factor: float = 0.4, v0: float = 0.1, damping: float = 0.3, kick: str = "mode",
                      seed: int = 0) -> dict:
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
    # A small imperfection starts the buckling: a velocity kick of the first
    # mode's shape, or random lateral velocities (y and z) of the same peak.
    s = np.linspace(0, L, n_elements + 1)
    if kick == "mode":
        rod.velocity_collection[1] = v0 * np.sin(math.pi * s / L)
    elif kick == "random":
        rod.velocity_collection[1:] = np.random.default_rng(seed).uniform(-v0, v0, (2, n_elements + 1))
    else:
        raise ValueError(f"kick must be 'mode' or 'random', got {kick!r}")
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


PE_KICK_SEEDS = 3  # PyElastica runs from random kicks (3-10 s each)
C3 = 1e3  # Pinned's default until 2026-12 (now 100); the pin's lateral reaction vanishes at the elastica, so c3 does not move it


def main(quick: bool = False) -> dict:
    pe_rows, rows = [], []
    n_list = [64] if quick else [64, 128]  # n = 32 misses 1% by discretisation (1.02e-2)
    seeds = range(3) if quick else range(10)
    try:
        import elastica  # noqa: F401
        have_pe = True
    except ImportError:
        have_pe = False
    for n in n_list:
        # PyElastica from the first-mode kick, and from random kicks (median)
        pe = {}
        if have_pe:
            # numba compiles PyElastica's kernels on first use: a short run first, not timed
            pyelastica_column(n, max_steps=2000, check_every=1000)
            max_steps = 60_000 if quick else 600_000
            mode = pyelastica_column(n, max_steps=max_steps, kick="mode")
            rand = [pyelastica_column(n, max_steps=max_steps, kick="random", seed=s)
                    for s in range(1 if quick else PE_KICK_SEEDS)]
            rand.sort(key=lambda r: r["wall_s"])
            for start, runs in (("mode", [mode]), ("random", rand)):
                med = runs[len(runs) // 2]
                pe[start] = med["wall_s"]
                pe_rows.append(dict(n=n, kick=start, runs=len(runs), wall_s=med["wall_s"], steps=med["steps"],
                                    rel_error=med["rel_error"], converged=all(r["converged"] for r in runs),
                                    walls=[r["wall_s"] for r in runs], us_per_step=med["us_per_step"]))
        else:
            pe_rows.append(dict(n=n, kick="-", wall_s=float("nan"),
                                note="pyelastica not installed: pip install -e '.[bench]'"))
        torchbundle_column(n)  # torch's one-off start-up, not timed (as numba's above)
        first = torchbundle_column(n, compiled=True, c3=C3)  # includes compiling (or loading it from the cache)
        configs = [dict(compiled=False, history_size=10, coordinates="edges"),
                   dict(compiled=True, history_size=10, coordinates="edges"),
                   dict(compiled=True, history_size=20, coordinates="edges"),
                   dict(compiled=False, history_size=10, coordinates="joints"),
                   dict(compiled=True, history_size=10, coordinates="joints"),
                   dict(compiled=True, history_size=20, coordinates="joints"),
                   # the default method, with its certificate (Newton on a single filament)
                   dict(compiled=False, history_size=10, coordinates="edges", method="auto")]
        for cfg in configs:
            for start in ("random", "mode"):
                # the mode start is deterministic: the median of 5 repeats of it
                row = seed_spread(n, seeds=seeds if start == "random" else ["mode"] * 5, c3=C3, **cfg)
                row["start"] = start
                row["speedup_vs_pyelastica"] = pe.get(start, float("nan")) / row["median_wall_s"]
                if cfg["compiled"] and cfg["history_size"] == 10 and cfg["coordinates"] == "edges" and start == "random":
                    row["first_call_wall_s"] = first["wall_s"]
                rows.append(row)
    out = dict(ratio=RATIO, c3=C3, pyelastica=pe_rows, rows=rows)
    save("peer", out)
    print(f"## Pinned column at {RATIO}·P_cr: wall time to 1% of the elastica's end shortening")
    print("PyElastica (numba kernels warmed up first; random kicks: the median run):")
    print(table(pe_rows, ["n", "kick", "runs", "wall_s", "steps", "rel_error", "converged", "us_per_step"],
                {"wall_s": ".2f", "rel_error": ".2e", "us_per_step": ".0f"}))
    print(f"\ntorchbundle, SciPy L-BFGS-B to gtol 1e-5, Pinned({C3:g}); random: median of {len(seeds)} seeds, "
          f"mode: median of 5 repeats; speed-up against PyElastica from the same kind of start "
          f"(first_call_wall_s includes compiling):")
    print(table(rows, ["n", "start", "method", "coordinates", "compiled", "certified", "history_size", "median_wall_s", "median_evaluations",
                       "min_evaluations", "max_evaluations", "within_1pct", "max_end_offset", "speedup_vs_pyelastica",
                       "first_call_wall_s"],
                {"median_wall_s": ".4f", "speedup_vs_pyelastica": ".0f", "max_end_offset": ".1e",
                 "first_call_wall_s": ".1f"}))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
