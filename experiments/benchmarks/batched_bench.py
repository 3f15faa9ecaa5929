"""Task 2: batched L-BFGS throughput. S scenes (their own seed and axial load)
of an axisymmetric 3×8×20 bundle, solved to gtol 1e-5 as one batch and as S
sequential solves, in the same process.

    python experiments/benchmarks/batched_bench.py [--quick]
"""
from __future__ import annotations

import argparse
import time

import common  # noqa: F401  (threads first)
import torch

import torchbundle as tb
from batched_v0 import batched_lbfgs as batched_v0
from common import save, table

GTOL = 1e-5


def bundle(S: int) -> tuple[tb.Model, torch.Tensor]:
    lat = tb.AxisymmetricLattice(3, 8, 20, 6.0, radius=1.0)
    nx = torch.linspace(0.2, 0.4, S, dtype=torch.float64) if S > 1 else torch.tensor([0.3], dtype=torch.float64)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(nx),
                           tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(1000.0), tb.Pinned(1000.0)])
    return model, model.initial_state(list(range(S)))


def main(quick: bool = False) -> dict:
    sizes = (1, 4) if quick else (1, 8, 32)
    rows = []
    for S in sizes:
        model, q0 = bundle(S)
        t = time.perf_counter()
        res = tb.minimize(model, q0, method="batched", gtol=GTOL, max_iter=5000, on_nonfinite="return",
                         certify=False)
        t_batch = time.perf_counter() - t
        t = time.perf_counter()
        old = batched_v0(model, q0, gtol=GTOL, max_iter=5000, on_nonfinite="return")
        t_old = time.perf_counter() - t
        t = time.perf_counter()
        seq = [tb.minimize(model.select(s), q0[s], method="lbfgs", gtol=GTOL, max_iter=5000, on_nonfinite="return",
                           certify=False)
               for s in range(S)]
        t_seq = time.perf_counter() - t
        # The same batch on a compiled model (the whole batch every step: one graph).
        compiled, _ = bundle(S)
        tb.compile(compiled)
        t = time.perf_counter()
        compiled.energy_and_grad(q0)
        t_compile = time.perf_counter() - t
        t = time.perf_counter()
        res_c = tb.minimize(compiled, q0, method="batched", gtol=GTOL, max_iter=5000, on_nonfinite="return",
                         certify=False)
        t_comp = time.perf_counter() - t
        # S sequential solves on the compiled model's per-scene copies (Model.select
        # copies reuse the graph of the same shape: no compile after the first).
        compiled.select(0).energy_and_grad(q0[0])
        t = time.perf_counter()
        seq_c = [tb.minimize(compiled.select(s), q0[s], method="lbfgs", gtol=GTOL, max_iter=5000,
                             on_nonfinite="return", certify=False) for s in range(S)]
        t_seq_c = time.perf_counter() - t
        e_seq = torch.stack([r.energy for r in seq])
        same = ((res.energy - e_seq).abs() <= 1e-6 * e_seq.abs()).float().mean().item()
        rows.append(dict(S=S, batched_s=t_batch, batched_v0_s=t_old, sequential_lbfgs_s=t_seq,
                         speedup_vs_sequential=t_seq / t_batch, speedup_vs_v0=t_old / t_batch,
                         batched_compiled_s=t_comp, compile_s=t_compile,
                         compiled_speedup_vs_sequential=t_seq / t_comp,
                         sequential_compiled_s=t_seq_c, compiled_speedup_vs_sequential_compiled=t_seq_c / t_comp,
                         converged_sequential_compiled=sum(bool(r.converged) for r in seq_c) / S,
                         converged_compiled=res_c.converged.float().mean().item(),
                         scenes_per_s=S / t_batch, converged=res.converged.float().mean().item(),
                         converged_sequential=sum(bool(r.converged) for r in seq) / S,
                         same_minimum=same, iterations_mean=res.iterations.float().mean().item(),
                         evaluations=res.evaluations, evaluations_v0=old.evaluations,
                         evaluations_sequential=sum(r.evaluations for r in seq)))
    out = dict(rows=rows, gtol=GTOL, problem="axisymmetric 3x8x20, L=6, Nx in [0.2, 0.4], Np=0.05, clamped+pinned")
    save("batched", out)
    print("## Batched L-BFGS: S scenes as one batch vs S sequential torch L-BFGS solves (gtol 1e-5)")
    print(table(rows, ["S", "batched_s", "batched_v0_s", "sequential_lbfgs_s", "speedup_vs_sequential",
                       "speedup_vs_v0", "converged", "same_minimum", "evaluations", "evaluations_sequential",
                       "batched_compiled_s", "compile_s", "compiled_speedup_vs_sequential", "sequential_compiled_s",
                       "compiled_speedup_vs_sequential_compiled"],
                {"batched_s": ".2f", "batched_v0_s": ".2f", "sequential_lbfgs_s": ".2f",
                 "speedup_vs_sequential": ".2f", "speedup_vs_v0": ".2f", "converged": ".2f", "same_minimum": ".2f",
                 "batched_compiled_s": ".2f", "compile_s": ".1f", "compiled_speedup_vs_sequential": ".2f",
                 "sequential_compiled_s": ".2f", "compiled_speedup_vs_sequential_compiled": ".2f"}))
    print("(batched and sequential: eager, the default path; batched_compiled: tb.compile(model), chunks of 8 "
          "scenes, compile_s not included; sequential_compiled: the compiled model's per-scene copies)")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
