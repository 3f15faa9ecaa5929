"""Task 1: energy + gradient of the axisymmetric 5×15 bundle, n = 40, every
term on, against the naive baseline (naive.py) in the same process.

    python experiments/benchmarks/eval_bench.py [--quick]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import common  # noqa: F401  (threads first)
import torch

import torchbundle as tb
from common import interleaved, save, table, thesis_model
from naive import NaiveBundle

COLD_COMPILE = r"""
import os, sys, time, tempfile
sys.path.insert(0, {here!r})
os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp()
import common, torch, torchbundle as tb
m = tb.compile(common.thesis_model({dtype}))
q = m.initial_state(0)
t = time.perf_counter(); m.energy_and_grad(q); print(time.perf_counter() - t)
"""


def naive_for(model: tb.Model) -> NaiveBundle:
    c = {t.name: t for t in model.terms}
    return NaiveBundle(model.lattice, b_int=float(c["bending"].b_int), b_ext=float(c["bending"].b_ext),
                       k=float(c["springs"].k), c1=float(c["non_overlap"].c1), c2=float(c["non_overlap"].c2),
                       c3=float(c["clamped"].c3), nx=float(c["axial"].force), np_=float(c["radial_pinch"].force),
                       nrot=float(c["rotation"].force), dtype=model.dtype)


def check_against_naive(model, naive, q) -> dict:
    ours = model.energies(q)
    theirs = naive.energies(q)
    rel = {k: abs(float(ours[k]) - float(theirs[k])) / max(abs(float(theirs[k])), 1e-300) for k in theirs}
    e0, g0 = naive.energy_and_grad(q)
    e1, g1 = model.energy_and_grad(q)
    gerr = float((g1 - g0).abs().max() / g0.abs().max())
    worst = max(rel.values())
    tol = 1e-12 if q.dtype == torch.float64 else 1e-4
    if worst > tol or gerr > tol:
        raise AssertionError(f"library and naive baseline disagree: energies {rel}, gradient {gerr}")
    return dict(max_rel_energy_diff=worst, max_rel_grad_diff=gerr)


def per_term(model, q, number, repeat) -> list[dict]:
    """Eager forward + backward of each term alone (geometry included), and the geometry alone."""
    def run(term):
        def f():
            qq = q.detach().requires_grad_(True)
            geom = model.geometry(qq)
            e = geom.x.sum() * 0 if term is None else term.energy(geom)
            torch.autograd.grad(e.sum(), qq)
        return f

    fns = {"geometry": run(None)}
    fns.update({t.name: run(t) for t in model.terms})
    times = interleaved(fns, number=number, repeat=repeat)
    geo = times["geometry"]
    return [dict(term=k, ms=v * 1e3, ms_minus_geometry=(v - geo) * 1e3 if k != "geometry" else v * 1e3)
            for k, v in times.items()]


def main(quick: bool = False) -> dict:
    number, repeat = (10, 3) if quick else (40, 9)
    out = {"rows": []}
    for dtype in (torch.float64, torch.float32):
        model = thesis_model(dtype=dtype)
        naive = naive_for(model)
        q = model.initial_state(0) * 4  # angles up to 0.2: every term active
        out[f"agreement_{str(dtype)[6:]}"] = check_against_naive(model, naive, q)
        compiled = tb.compile(thesis_model(dtype=dtype))
        t = time.perf_counter()
        compiled.energy_and_grad(q)
        compile_s = time.perf_counter() - t
        ec, gc = compiled.energy_and_grad(q)
        ee, ge = model.energy_and_grad(q)
        fns = {"naive": lambda: naive.energy_and_grad(q), "eager": lambda: model.energy_and_grad(q),
               "compiled": lambda: compiled.energy_and_grad(q)}
        times = interleaved(fns, number=number, repeat=repeat)
        for k, v in times.items():
            out["rows"].append(dict(dtype=str(dtype)[6:], variant=k, ms=v * 1e3, speedup=times["naive"] / v,
                                    compile_s=compile_s if k == "compiled" else 0.0,
                                    max_rel_grad_diff_vs_eager=float((gc - ge).abs().max() / ge.abs().max())
                                    if k == "compiled" else 0.0))
        if dtype == torch.float64:
            out["per_term"] = per_term(model, q, number, repeat)
    if not quick:
        here = os.path.dirname(os.path.abspath(__file__))
        res = subprocess.run([sys.executable, "-c", COLD_COMPILE.format(here=here, dtype="")], capture_output=True,
                             text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
        out["cold_compile_s"] = float(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 else None
    save("eval", out)
    print("## Energy + gradient, axisymmetric 5x15, n = 40, every term (ms per evaluation)")
    print(table(out["rows"], ["dtype", "variant", "ms", "speedup", "compile_s"], {"ms": ".3f", "speedup": ".2f",
                                                                                    "compile_s": ".1f"}))
    if "cold_compile_s" in out:
        print(f"cold compile (empty inductor cache): {out['cold_compile_s']} s")
    print("\n## Per-term split (eager float64, forward + backward, ms)")
    print(table(out["per_term"], ["term", "ms", "ms_minus_geometry"], {"ms": ".3f", "ms_minus_geometry": ".3f"}))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
