"""Euler loads of five end conditions at n = 16, 32, 64 (docs/model-physics.md §4 table).

    OMP_NUM_THREADS=1 python experiments/convergence/euler_ends.py
"""
import math, time, torch, torchbundle as tb
def build(n, bcs):
    lat = tb.CartesianLattice(1, 1, n, 1.0)
    def f(P):
        return tb.Model(lat, [tb.Bending(1.0, 1.0), tb.AxialLoad(P)], boundary=bcs())
    return f
cases = {
 "clamped_free": (lambda: [tb.ClampedJoint(end="base")], 0.25),
 "pinned_pinned": (lambda: [tb.Pinned(1e8)], 1.0),
 "clamped_pinned": (lambda: [tb.ClampedJoint(end="base"), tb.Pinned(1e8)], 2.045752),
 "clamped_clamped": (lambda: [tb.ClampedJoint(), tb.Pinned(1e8)], 4.0),
 "clamped_guided": (lambda: [tb.ClampedJoint()], 1.0),
}
for name, (bcs, c) in cases.items():
    exact = c * math.pi ** 2
    errs = []
    for n in (16, 32, 64):
        t=time.time()
        P = tb.stability.critical_load(build(n, bcs), 0.05 * exact, 1.5 * exact, rtol=1e-10, method="dense")
        errs.append((P - exact) / exact)
        print(name, n, P, P/math.pi**2, errs[-1], f"{time.time()-t:.2f}s")
    print("  ratios", errs[0]/errs[1], errs[1]/errs[2])
