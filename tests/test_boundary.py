"""Boundary conditions per end: each Euler load with the O(1/n²) joint clamp."""
import math

import pytest
import torch

import torchbundle as tb

# Euler loads P L²/B of the four textbook columns; clamped-pinned from tan(βL) = βL, βL = 4.493409457909064.
EULER = {
    "clamped_free": (lambda: [tb.ClampedJoint(end="base")], math.pi ** 2 / 4),
    "pinned_pinned": (lambda: [tb.Pinned(1e8)], math.pi ** 2),
    "clamped_pinned": (lambda: [tb.ClampedJoint(end="base"), tb.Pinned(1e8)], 4.493409457909064 ** 2),
    "clamped_clamped": (lambda: [tb.ClampedJoint(), tb.Pinned(1e8)], 4 * math.pi ** 2),
    # both ends clamped, the far one free to slide sideways (what bc=rotation builds)
    "clamped_guided": (lambda: [tb.ClampedJoint()], math.pi ** 2),
}


def critical(n, bcs, exact, B=1.0, L=1.0):
    lat = tb.CartesianLattice(1, 1, n, L)
    return tb.stability.critical_load(
        lambda P: tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(P)], boundary=bcs()),
        0.9 * exact * B / L ** 2, 1.05 * exact * B / L ** 2, rtol=1e-9, method="dense")


@pytest.mark.slow  # 2-8 s each on the shared machine
@pytest.mark.parametrize("case", sorted(EULER))
def test_euler_load_of_each_end_condition_converges_as_one_over_n_squared(case):
    bcs, c = EULER[case]
    B, L = 0.7, 1.3
    exact = c * B / L ** 2
    e8, e16 = ((critical(n, bcs, c, B, L) - exact) / exact for n in (8, 16))
    assert abs(e16) < 0.015, (case, e16)
    assert 3.7 < e8 / e16 < 4.3, (case, e8, e16)  # measured 3.96-4.0 (n = 16, 32, 64 too)


def test_clamp_ends_select_their_edges():
    lat = tb.CartesianLattice(1, 2, 5, 1.0)
    q = torch.zeros(2, 2, 5, dtype=torch.float64)
    q[0, :, 0], q[1, :, -1] = 0.3, -0.2
    for cls in (lambda e: tb.Clamped(2.0, end=e), lambda e: tb.ClampedJoint(end=e)):
        m = {e: tb.Model(lat, [tb.Bending(1.0, 1.0)], boundary=cls(e)) for e in ("base", "far", "both")}
        e = {k: float(v.energies(q)[v.terms[-1].name]) for k, v in m.items()}
        assert e["base"] > 0 and e["far"] > 0 and e["base"] != e["far"]
        assert e["both"] == pytest.approx(e["base"] + e["far"], rel=1e-14)
    assert float(tb.Model(lat, [], boundary=tb.Clamped(2.0, end="base")).energy(q)) == pytest.approx(2 * 2 * 0.09)


def test_pinned_base_is_pinned_by_construction():
    lat = tb.CartesianLattice(1, 2, 5, 1.0)
    q = tb.Model(lat).initial_state(0, 0.4)
    far, both, base = (tb.Model(lat, [], boundary=tb.Pinned(3.0, end=e)) for e in ("far", "both", "base"))
    assert float(far.energy(q)) > 0 and float(both.energy(q)) == float(far.energy(q))
    assert float(base.energy(q)) == 0.0 and base.terms[0].is_zero()
    assert len(tb.Model(lat, [], boundary=tb.Pinned(3.0, end="base"), skip_zero=True).terms) == 0


@pytest.mark.parametrize("make", [lambda e: tb.Clamped(end=e), lambda e: tb.ClampedJoint(end=e),
                                  lambda e: tb.Pinned(end=e)])
def test_bad_end_is_named(make):
    with pytest.raises(ValueError, match=r"end must be one of \('base', 'far', 'both'\), got 'top'"):
        make("top")
    with pytest.raises(ValueError, match="end must be one of"):
        make(1)
