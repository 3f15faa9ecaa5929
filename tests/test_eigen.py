"""Hessian eigenpairs and critical loads (torchbundle.stability) against Euler's column."""
import math

import numpy as np
import pytest
import torch

import torchbundle as tb
from torchbundle import stability as st

B, L = 1.0, 1.0
EULER = {"pinned": math.pi ** 2 * B / L ** 2, "joint": 4 * math.pi ** 2 * B / L ** 2,
         "clamp": 4 * math.pi ** 2 * B / L ** 2}


def builder(n, bc, c3=1e7):
    def build(P):
        lat = tb.CartesianLattice(1, 1, n, L)
        bnd = {"pinned": [tb.Pinned(c3)], "joint": [tb.ClampedJoint(), tb.Pinned(c3)],
               "clamp": [tb.Clamped(c3), tb.Pinned(c3)]}[bc]
        return tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(P)], bnd)
    return build


def mode_profile(model, v):
    """Lateral deflection (n+1,) of the small-amplitude mode v along its principal direction."""
    eps = 1e-6 / float(v.abs().max())
    x = model.positions(eps * v)
    d = (x[0, :, 1:] - model.lattice.base[0, 1:]).numpy()
    u, s, vt = np.linalg.svd(d, full_matrices=False)
    return d @ vt[0]


def corr(a, b):
    return abs(np.corrcoef(a, b)[0, 1])


@pytest.mark.parametrize("bc", ["pinned", "joint"])
def test_euler_load_within_half_percent_at_n64(bc):
    pc = st.critical_load(builder(64, bc), 0.5 * EULER[bc], 1.5 * EULER[bc])
    assert abs(pc - EULER[bc]) / EULER[bc] < 5e-3


def test_thesis_clamp_tends_to_clamped_length_L_minus_r():
    n = 64
    pc = st.critical_load(builder(n, "clamp"), 20.0, 60.0)
    r = L / n
    assert abs(pc - 4 * math.pi ** 2 * B / (L - r) ** 2) / pc < 2e-3
    assert (pc - EULER["clamp"]) / EULER["clamp"] > 0.02  # a visible O(1/n) excess over 4π²B/L²


def test_axial_load_shifts_the_diagonal_by_minus_P_r():
    # At q = 0 the axial load adds exactly -P r to every diagonal entry: P_cr = λ_min(H0)/r.
    n = 32
    build = builder(n, "pinned")
    lam0 = st.lowest_eigenvalue(build(0.0))
    P = 3.7
    lamP = st.lowest_eigenvalue(build(P))
    assert lamP == pytest.approx(lam0 - P * L / n, rel=1e-9, abs=1e-9)
    pc = st.critical_load(build, 1.0, 20.0, rtol=1e-10)
    assert pc == pytest.approx(lam0 / (L / n), rel=1e-8)


def test_convergence_orders():
    ns = [16, 32]
    orders = {}
    for bc in ("pinned", "joint", "clamp"):
        err = [abs(st.critical_load(builder(n, bc), 0.5 * EULER[bc], 1.5 * EULER[bc]) - EULER[bc]) / EULER[bc]
               for n in ns]
        orders[bc] = math.log(err[0] / err[1], 2)
    assert orders["pinned"] == pytest.approx(2.0, abs=0.1)
    assert orders["joint"] == pytest.approx(2.0, abs=0.1)
    assert orders["clamp"] == pytest.approx(1.0, abs=0.15)


def test_pinned_mode_is_a_half_sine():
    n = 64
    build = builder(n, "pinned")
    pc = st.critical_load(build, 5.0, 15.0)
    m = build(pc)
    ev = st.lowest_eigenvalues(m, k=1)
    assert abs(float(ev.values[0])) < 1e-3 * EULER["pinned"] * L / n
    s = np.arange(n + 1) * L / n
    assert corr(mode_profile(m, ev.vectors[0]), np.sin(math.pi * s / L)) > 0.99


def test_clamped_mode_is_one_minus_cosine():
    n = 64
    build = builder(n, "joint")
    m = build(st.critical_load(build, 20.0, 60.0))
    v = st.lowest_eigenvalues(m, k=1).vectors[0]
    s = np.arange(n + 1) * L / n
    prof = mode_profile(m, v)
    assert corr(prof, 1 - np.cos(2 * math.pi * s / L)) > 0.99
    assert corr(prof, np.sin(math.pi * s / L)) < 0.99  # the check tells the two modes apart


def test_eigsh_agrees_with_dense_without_forming_the_hessian():
    lat = tb.AxisymmetricLattice(2, 5, 8, 4.0)
    m = tb.Model(lat, [tb.Bending(1, 10), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.2)],
                 [tb.Pinned(100.0)])
    q = 0.02 * m.initial_state(1)
    dense = st.lowest_eigenvalues(m, q, k=4, method="dense")
    it = st.lowest_eigenvalues(m, q, k=4, method="eigsh", tol=1e-12)
    assert it.method == "eigsh" and it.products > 0
    assert torch.allclose(it.values, dense.values, rtol=1e-6, atol=1e-8)
    # eigenvectors: unit norm, H v = λ v
    op = st.HessianOperator(m, q)
    for lam, v in zip(it.values, it.vectors):
        assert float(torch.linalg.vector_norm(v)) == pytest.approx(1.0)
        assert torch.allclose(op.matvec(v), lam * v, atol=1e-6 * float(dense.values.abs().max() + 1))


def test_hessian_vector_product_matches_finite_differences():
    lat = tb.CartesianLattice(2, 2, 5, 2.0)
    m = tb.Model(lat, [tb.Bending(1, 2), tb.Springs(0.1), tb.AxialLoad(0.3)], [tb.Pinned(10.0)])
    q = m.initial_state(3)
    v = m.initial_state(4)
    hv = st.hessian_vector_product(m, q, v)
    h = 1e-6
    fd = (m.energy_and_grad(q + h * v)[1] - m.energy_and_grad(q - h * v)[1]) / (2 * h)
    assert torch.allclose(hv, fd, rtol=1e-5, atol=1e-7)


def test_batch_of_scenes_gives_each_its_own_eigenvalues():
    lat = tb.CartesianLattice(1, 1, 16, 1.0)
    loads = torch.tensor([0.0, 2.0])
    m = tb.Model(lat, [tb.Bending(1, 1), tb.AxialLoad(loads)], [tb.Pinned(1e5)])
    ev = st.lowest_eigenvalues(m, m.reference_state([2]), k=2)
    assert ev.values.shape == (2, 2) and ev.vectors.shape == (2, 2, 2, 1, 16)
    assert float(ev.values[0, 0] - ev.values[1, 0]) == pytest.approx(2.0 / 16, rel=1e-9)


def test_bad_inputs_raise_with_the_argument_named():
    build = builder(16, "pinned")
    with pytest.raises(ValueError, match="no sign change"):
        st.critical_load(build, 1.0, 2.0)
    with pytest.raises(ValueError, match="lo < hi"):
        st.critical_load(build, 12.0, 5.0)
    with pytest.raises(TypeError, match="hi must be a finite number"):
        st.critical_load(build, 1.0, "x")
    with pytest.raises(ValueError, match="rtol"):
        st.critical_load(build, 1.0, 20.0, rtol=0)
    with pytest.raises(TypeError, match="must return a torchbundle Model"):
        st.critical_load(lambda P: None, 1.0, 20.0)
    m = build(0.0)
    with pytest.raises(ValueError, match="k must be"):
        st.lowest_eigenvalues(m, k=0)
    with pytest.raises(ValueError, match="k must be"):
        st.lowest_eigenvalues(m, k=32)
    with pytest.raises(ValueError, match="method must be one of"):
        st.lowest_eigenvalues(m, method="qr")
    with pytest.raises(ValueError, match="q must have shape"):
        st.lowest_eigenvalues(m, torch.zeros(2, 1, 5, dtype=torch.float64))
    with pytest.raises(TypeError, match="model must be a torchbundle Model"):
        st.lowest_eigenvalues(object())
