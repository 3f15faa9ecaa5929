"""Gradient check of differentiable equilibria (issue 15): implicit gradients
against central finite differences of full re-solves.

    python experiments/fit/gradcheck.py [--out experiments/fit/results/gradcheck.json]

Two scenes:

* a single pinned filament above its Euler load (B, N_x): end shortening and
  total energy; plus dΔ/dP and dΔ/dB against the elastica's exact ones
  (at the discrete model's own P_cr, so only the shape's O(1/n²) error
  remains), at n = 32 and n = 64.
  A buckled filament turns freely about its axis: its Hessian is singular
  there, and the implicit solve projects out that flat direction
  (``nullspace="project"``; both quantities are invariant under it);
* a small axisymmetric bundle (2 rings of 4, n = 6; the project's material,
  clamped + pinned) under an axial load and a radial pinch: end shortening,
  pinch depth and total energy with respect to B_int, B_ext, K, C1, N_x, N_p.

Every equilibrium (the base one and each finite-difference re-solve) is
solved by SciPy L-BFGS-B to a gradient RMS of 1e-8 and then Newton steps
(``tb.implicit.refine``) to a gradient RMS below 1e-13; each re-solve starts
from the base equilibrium. The step is ``h = 1e-4 |θ|`` (central difference,
truncation ~h²). The relative error is ``|implicit - FD| / |FD|``.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

import torchbundle as tb
from torchbundle import implicit
from torchbundle.analysis import measures

f64 = torch.float64
H_REL = 1e-4
GTOL = 1e-13


def tight(model, q0, **kw):
    m = implicit.detached(model)
    res = tb.minimize(m, q0, method="scipy", gtol=1e-8, max_iter=20000)
    q, rms = implicit.refine(m, res.q, steps=8, gtol=GTOL, **kw)
    return q, float(rms.max())


# -- single filament ----------------------------------------------------------------
def elastica_slope(ratio: float) -> tuple[float, float]:
    """``Δ/L`` and ``d(Δ/L)/d(P/P_cr)`` of the pinned elastica (exact, by the
    complete elliptic integrals: P/P_cr = (2K/π)², Δ/L = 2(1 - E/K), m = k²)."""
    from scipy.optimize import brentq
    from scipy.special import ellipe, ellipk

    m = brentq(lambda m: (2 * ellipk(m) / math.pi) ** 2 - ratio, 1e-14, 1 - 1e-15)
    K, E = ellipk(m), ellipe(m)
    dK = (E - (1 - m) * K) / (2 * m * (1 - m))
    dE = (E - K) / (2 * m)
    drho = 8 * K * dK / math.pi ** 2
    dshort = -2 * (dE * K - E * dK) / K ** 2
    return 2 * (1 - E / K), dshort / drho


def filament(n: int = 32, L: float = 1.0, B0: float = 1.0, ratio: float = 1.3, c3: float = 1e4,
             fd_check: bool = True) -> dict:
    def build(B, P):
        return tb.Model(tb.CartesianLattice(1, 1, n, L), [tb.Bending(B, B), tb.AxialLoad(P)], tb.Pinned(c3))

    pcr_n = tb.stability.critical_load(lambda P: build(B0, P), 0.5 * math.pi ** 2 * B0 / L ** 2,
                                       1.5 * math.pi ** 2 * B0 / L ** 2, rtol=1e-12)
    P0 = ratio * pcr_n
    base = {"B": B0, "N_x": P0}

    def quantities(model, q):
        x = model.positions(q)
        return {"end_shortening": (L - x[..., 0, -1, 0]) / L, "energy": model.energy(q)}

    m0 = build(B0, P0)
    q0, rms0 = tight(m0, m0.initial_state(0), nullspace="project")
    ps = {k: torch.tensor(v, dtype=f64, requires_grad=True) for k, v in base.items()}
    m = build(ps["B"], ps["N_x"])
    qa = implicit.attach(m, q0, nullspace="project")
    vals = quantities(m, qa)
    rows, worst = [], 0.0
    for qn, val in vals.items():
        grads = torch.autograd.grad(val, list(ps.values()), retain_graph=True)
        for (pn, p), g in zip(ps.items(), grads):
            if not fd_check:
                rows.append({"quantity": qn, "param": pn, "implicit": float(g), "fd": None, "rel_err": None})
                continue
            h = H_REL * abs(base[pn])
            out = []
            for sgn in (1, -1):
                pp = dict(base, **{pn: base[pn] + sgn * h})
                mm = build(pp["B"], pp["N_x"])
                qq, _ = implicit.refine(mm, q0, steps=8, gtol=GTOL, nullspace="project")
                out.append(float(quantities(mm, qq)[qn]))
            fd = (out[0] - out[1]) / (2 * h)
            err = abs(float(g) - fd) / abs(fd)
            worst = max(worst, err)
            rows.append({"quantity": qn, "param": pn, "implicit": float(g), "fd": fd, "rel_err": err})
    # against the exact elastica, at the discrete P_cr: Δ/L = f(P/P_cr), P_cr ∝ B
    short, slope = elastica_slope(P0 / pcr_n)
    d_dP = [r for r in rows if r["quantity"] == "end_shortening" and r["param"] == "N_x"][0]["implicit"]
    d_dB = [r for r in rows if r["quantity"] == "end_shortening" and r["param"] == "B"][0]["implicit"]
    exact_dP = slope / pcr_n
    exact_dB = -slope * (P0 / pcr_n) / B0
    return {"scene": f"single pinned filament n={n}, L={L}, B={B0}, Pinned({c3:g}), N_x = {ratio} P_cr_n "
                     f"(P_cr_n = {pcr_n:.10g})",
            "grad_rms_base": rms0, "rows": rows, "worst_rel_err_vs_fd": worst,
            "elastica": {"n": n, "shortening_model": float(vals["end_shortening"].detach()), "shortening_exact": short,
                         "dshort_dP_implicit": d_dP, "dshort_dP_exact": exact_dP,
                         "dshort_dP_rel_err": abs(d_dP - exact_dP) / abs(exact_dP),
                         "dshort_dB_implicit": d_dB, "dshort_dB_exact": exact_dB,
                         "dshort_dB_rel_err": abs(d_dB - exact_dB) / abs(exact_dB)}}


# -- axisymmetric bundle ------------------------------------------------------------
BUNDLE = {"B_int": 0.01, "B_ext": 0.1, "K": 0.07, "C1": 1e-3, "N_x": 0.1, "N_p": 0.1}


def bundle_model(p, l: int = 2, m: int = 4, n: int = 6):
    lat = tb.AxisymmetricLattice(l, m, n, 1.0)
    return tb.Model(lat, [tb.Bending(p["B_int"], p["B_ext"]), tb.Springs(p["K"]), tb.NonOverlap(p["C1"], 4.0),
                          tb.AxialLoad(p["N_x"]), tb.RadialPinchLoad(p["N_p"])],
                    [tb.Clamped(100.0), tb.Pinned(100.0)])


def bundle() -> dict:
    def quantities(model, q):
        x = model.positions(q)
        lat = model.lattice
        return {"end_shortening": measures.end_shortening(x, lat).mean(-1),
                "pinch_depth": measures.pinch_depth(x, lat)[0], "energy": model.energy(q)}

    m0 = bundle_model(BUNDLE)
    q0, rms0 = tight(m0, m0.initial_state(0))
    lam = float(implicit.HessianSolver(m0, q0).min_eigenvalue[0])
    ps = {k: torch.tensor(v, dtype=f64, requires_grad=True) for k, v in BUNDLE.items()}
    m = bundle_model(ps)
    qa = implicit.attach(m, q0)
    vals = quantities(m, qa)
    fdvals = {}
    for pn in BUNDLE:
        h = H_REL * abs(BUNDLE[pn])
        out = []
        for sgn in (1, -1):
            mm = bundle_model(dict(BUNDLE, **{pn: BUNDLE[pn] + sgn * h}))
            qq, _ = implicit.refine(mm, q0, steps=8, gtol=GTOL)
            out.append({k: float(v) for k, v in quantities(mm, qq).items()})
        fdvals[pn] = {k: (out[0][k] - out[1][k]) / (2 * h) for k in out[0]}
    rows, worst = [], 0.0
    for qn, val in vals.items():
        grads = torch.autograd.grad(val, list(ps.values()), retain_graph=True)
        for (pn, p), g in zip(ps.items(), grads):
            fd = fdvals[pn][qn]
            err = abs(float(g) - fd) / abs(fd)
            worst = max(worst, err)
            rows.append({"quantity": qn, "param": pn, "implicit": float(g), "fd": fd, "rel_err": err})
    return {"scene": "axisymmetric bundle l=2, m=4, n=6, L=1, radius 1, Bending(B_int, B_ext), Springs(K), "
                     "NonOverlap(C1, 4), AxialLoad(N_x), RadialPinchLoad(N_p), Clamped(100) + Pinned(100); "
                     + ", ".join(f"{k}={v:g}" for k, v in BUNDLE.items()),
            "grad_rms_base": rms0, "min_eigenvalue": lam, "quantities": {k: float(v.detach()) for k, v in vals.items()},
            "rows": rows, "worst_rel_err_vs_fd": worst}


def table(rows) -> str:
    out = ["| quantity | param | implicit | central FD | rel. error |", "|---|---|---|---|---|"]
    for r in rows:
        if r["fd"] is None:
            continue
        out.append(f"| {r['quantity']} | {r['param']} | {r['implicit']:.10g} | {r['fd']:.10g} | {r['rel_err']:.1e} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="experiments/fit/results/gradcheck.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    record = {"h_rel": H_REL, "newton_gtol": GTOL, "filament": filament(), "bundle": bundle(),
              "elastica_n64": filament(n=64, fd_check=False)["elastica"]}
    record["seconds"] = time.perf_counter() - t0
    for key in ("filament", "bundle"):
        r = record[key]
        print(f"## {key}: {r['scene']}\nbase gradient RMS {r['grad_rms_base']:.2e}; worst relative error vs FD "
              f"{r['worst_rel_err_vs_fd']:.2e}\n")
        print(table(r["rows"]) + "\n")
    for e in (record["filament"]["elastica"], record["elastica_n64"]):
        print(f"elastica n={e['n']}: Δ/L model {e['shortening_model']:.8f} exact {e['shortening_exact']:.8f}; dΔ/dP implicit "
              f"{e['dshort_dP_implicit']:.8g} exact {e['dshort_dP_exact']:.8g} (rel {e['dshort_dP_rel_err']:.2e}); "
              f"dΔ/dB implicit {e['dshort_dB_implicit']:.8g} exact {e['dshort_dB_exact']:.8g} "
              f"(rel {e['dshort_dB_rel_err']:.2e})")
    print(f"total {record['seconds']:.1f} s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
