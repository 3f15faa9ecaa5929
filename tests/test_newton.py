"""The Newton solver's pieces (sparse Hessian, factorisation, certificate,
escape, auto) against dense references and known answers."""
import math

import numpy as np
import pytest
import torch

import torchbundle as tb
import torchbundle.solvers.dispatch as minimize_module
from torchbundle.solvers.certify import certify
from torchbundle.solvers.hessian import Factor, HessianAssembler, distance2_colouring, filament_graph

PI2 = math.pi ** 2


def rod(n, load, boundary, B=1.0, L=1.0):
    lat = tb.CartesianLattice(1, 1, n, L)
    return tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(load)], boundary=boundary)


def first_mode(model, amplitude=0.01):
    n = model.lattice.n
    s = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0, 0] = amplitude * math.pi * torch.cos(math.pi * s)
    return q


def bundle(kind="axisymmetric", n=3, dtype=torch.float64):
    if kind == "axisymmetric":
        lat = tb.AxisymmetricLattice(3, 8, n, 1.4)
        loads = [tb.AxialLoad(0.3), tb.RadialPinchLoad(0.05)]
    elif kind == "cartesian":
        lat = tb.CartesianLattice(4, 4, n, 1.4)
        loads = [tb.AxialLoad(0.3), tb.PinchLoad(0.05, 0.0)]
    else:
        rng = np.random.default_rng(0)
        pts = np.concatenate([[[0.0, 0.0]], 0.5 * np.c_[np.cos(np.arange(5) * 1.26), np.sin(np.arange(5) * 1.26)],
                              np.c_[np.cos(np.arange(8) * 0.785), np.sin(np.arange(8) * 0.785)]])
        pts[1:] += 0.02 * rng.standard_normal(pts[1:].shape)
        lat = tb.TriangulatedLattice(pts, n, 1.4)
        loads = [tb.AxialLoad(0.3), tb.RadialPinchLoad(0.05)]
    terms = [tb.Bending(0.01, 0.1), tb.Springs(0.07), tb.NonOverlap(1e-3, 4.0)] + loads
    return tb.Model(lat, terms, boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], dtype=dtype)


@pytest.mark.parametrize("kind", ["axisymmetric", "cartesian", "triangulated"])
def test_sparse_hessian_equals_the_dense_hessian(kind):
    model = bundle(kind)
    q = model.initial_state(3, amplitude=0.2)
    asm = HessianAssembler(model)
    H = asm.assemble(q).toarray()
    ref = tb.stability.HessianOperator(model, q).dense().numpy()
    assert not asm.dense  # the lattice's pattern held, no dense fallback
    if kind != "triangulated":  # 14 points: every pair is within two steps
        assert asm.num_products < model.lattice.num_filaments * 2 * model.lattice.n
    np.testing.assert_allclose(H, ref, atol=1e-10 * np.abs(ref).max())


def test_colouring_is_distance_two():
    lat = tb.AxisymmetricLattice(5, 15, 3, 1.4)
    adj = filament_graph(lat)
    colour = distance2_colouring(adj)
    for f in range(lat.num_filaments):
        closed = adj[f] | {f}
        for g in closed:
            for h in adj[g] | {g}:
                assert h == f or colour[h] != colour[f]


class FarCoupling(tb.EnergyTerm):
    """Couples the first and the last filament, which are not lattice neighbours."""
    name = "far"

    def __init__(self, c=1.0):
        super().__init__()
        self.coefficient("c", c, nonnegative=True)

    def energy(self, geom):
        d = geom.x[..., 0, :, :] - geom.x[..., -1, :, :]
        return self.c * (d ** 2).sum((-1, -2)) ** 2


def test_a_term_beyond_the_pattern_falls_back_to_the_dense_hessian():
    base = bundle("cartesian", n=3)
    model = tb.Model(base.lattice, list(base.terms) + [FarCoupling(0.5)])
    q = model.initial_state(1, amplitude=0.2)
    asm = HessianAssembler(model)
    H = asm.assemble(q).toarray()
    ref = tb.stability.HessianOperator(model, q).dense().numpy()
    assert asm.dense
    np.testing.assert_allclose(H, ref, atol=1e-10 * np.abs(ref).max())


def test_factor_reports_positive_definiteness_dense_and_sparse():
    import scipy.sparse as sp
    A = sp.diags([[2.0, 3.0, -1.0, 4.0]], [0]).tocsr()
    for limit in (4000, 0):
        assert not Factor(A, dense_limit=limit).pd
        f = Factor(A, 1.5, dense_limit=limit)
        assert f.pd
        np.testing.assert_allclose(f.solve(np.ones(4)), 1 / np.array([3.5, 4.5, 0.5, 5.5]))


def test_newton_finishes_a_stiff_penalty_scene_that_lbfgs_cannot():
    """Clamped(1e4) + Pinned(1e4) at 1.1 clamped-clamped loads: L-BFGS stalls far above 1e-9."""
    B, L, n = 0.7, 2.3, 24
    model = rod(n, 1.1 * 4 * PI2 * B / L ** 2, [tb.Clamped(1e4), tb.Pinned(1e4)], B=B, L=L)
    q0 = model.initial_state(0)
    lb = tb.minimize(model, q0, method="lbfgs", gtol=1e-9, max_iter=400, certify=False)
    assert not bool(lb.converged)
    res = tb.minimize(model, q0, method="newton", gtol=1e-9)
    assert bool(res.converged) and bool(res.stable), res.message
    assert float(res.grad_rms) <= 1e-9
    assert int(res.iterations) < 40
    shortening = (L - model.positions(res.q)[0, -1, 0].item()) / L
    assert shortening > 1e-3  # buckled, not the straight saddle


def test_certificate_matches_the_dense_lowest_eigenvalue():
    model = bundle("axisymmetric")
    res = tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-9)
    ref = torch.linalg.eigvalsh(tb.stability.HessianOperator(model, res.q).dense())[0].item()
    assert res.min_eigenvalue.item() == pytest.approx(ref, rel=1e-6)
    assert bool(res.stable) and res.status == "converged"


def test_certificate_at_the_straight_column_above_euler_is_a_saddle():
    """q = 0 is an equilibrium at any load; above P_cr its lowest eigenvalue is
    (P_cr - P) r < 0 to O(1/n^2): converged, not stable, status 'saddle'."""
    n = 16
    model = rod(n, 1.5 * PI2, tb.Pinned(1e4))
    q0 = model.reference_state()
    res = tb.minimize(model, q0, method="lbfgs", gtol=1e-8, escape=False)
    assert bool(res.converged)
    assert res.stable is not None and not bool(res.stable)
    assert res.status == "saddle"
    r = model.lattice.r
    assert res.min_eigenvalue.item() == pytest.approx((PI2 - 1.5 * PI2) * r, rel=0.02)
    assert "saddle" in res.message


# -- the certificate's decision at its tolerance -------------------------------------------------
# ``stable`` is ``lowest eigenvalue > -tol`` (torchbundle/solvers/certify.py). Every saddle above
# has lambda ~ -0.3 and every minimum lambda >~ 0.1, far from -tol ~ 1e-6, so a decision that
# is wrong by far more than tol passed them all (issue 23 item 21). These place the lowest
# eigenvalue at a few tenths of tol on either side of -tol.
def known_hessian(lowest, shape=(2, 4, 6), seed=0):
    """A dense symmetric H (scipy csr) with eigenvalues ``lowest * tol`` and 1..3, where tol is
    the certificate's 1e-8 max|diag H| (the lowest eigenvalue moves the diagonal by ~1e-16 of it)."""
    import scipy.sparse as sp

    N = math.prod(shape)
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((N, N)))
    w = np.linspace(1.0, 3.0, N)
    tol = 1e-8 * np.abs(np.einsum("ij,j,ij->i", Q, w, Q)).max()
    w[0] = lowest * tol
    H = (Q * w) @ Q.T
    return sp.csr_matrix((H + H.T) / 2), torch.zeros(shape, dtype=torch.float64), w[0]


@pytest.mark.parametrize("shape", [(2, 4, 6), (2, 1, 1)], ids=["sparse", "dense"])
@pytest.mark.parametrize("lowest, stable", [(-1.5, False), (-0.5, True), (0.5, True)])
def test_certificate_decides_at_minus_tol_on_a_known_hessian(shape, lowest, stable):
    H, q, lam = known_hessian(lowest, shape)
    cert = certify(None, q, H=H)
    assert cert.tol == pytest.approx(1e-8 * np.abs(H.diagonal()).max(), rel=1e-12)
    assert cert.min_eigenvalue == pytest.approx(lam, rel=1e-6)
    assert cert.stable is stable, (cert.min_eigenvalue, cert.tol, cert.how)
    if cert.negatives is not None:  # counted where the path knows it (dense, or positive definite)
        assert cert.negatives == (1 if lam < 0 else 0)


def rod_with_lowest_eigenvalue(lowest, hvp):
    """The straight pinned column (q = 0, an equilibrium at any load) with its lowest Hessian
    eigenvalue at ``lowest`` times the certificate's tol. The axial load adds -P r to every
    eigenvalue at q = 0, so lambda(P) = lambda(0) - P r: P is set from the dense lambda(0), then
    refined once for tol's own (small) dependence on P."""
    n = 16
    kw = dict(max_products=0) if hvp else {}  # 0: no assembly, Lanczos on Hessian-vector products
    model = rod(n, 0.0, tb.Pinned(1e4))
    q = model.reference_state()
    lam0 = torch.linalg.eigvalsh(tb.stability.HessianOperator(model, q).dense())[0].item()
    P = 0.0
    for _ in range(3):
        tol = certify(rod(n, P, tb.Pinned(1e4)), q, **kw).tol
        P = (lam0 - lowest * tol) / model.lattice.r
    model = rod(n, P, tb.Pinned(1e4))
    lam = torch.linalg.eigvalsh(tb.stability.HessianOperator(model, q).dense())[0].item()
    return model, q, lam, kw


@pytest.mark.parametrize("hvp", [False, True], ids=["assembled", "hessian-vector"])
@pytest.mark.parametrize("lowest, stable", [(-1.5, False), (-0.5, True), (0.5, True)])
def test_certificate_decides_at_minus_tol_near_the_euler_load(hvp, lowest, stable):
    model, q, lam, kw = rod_with_lowest_eigenvalue(lowest, hvp)
    cert = certify(model, q, **kw)
    assert lam / cert.tol == pytest.approx(lowest, rel=1e-3)  # the case is the one named
    assert cert.min_eigenvalue == pytest.approx(lam, rel=1e-4)
    assert cert.stable is stable, (cert.min_eigenvalue, cert.tol, cert.how)
    assert ("Hessian-vector" in cert.how) is hvp


def test_escape_leaves_the_saddle_for_the_elastica():
    from test_solve import elastica_shortening
    n = 32
    model = rod(n, 1.5 * PI2, tb.Pinned(1e4))
    res = tb.minimize(model, model.reference_state(), method="newton", gtol=1e-8)
    assert res.status == "converged" and bool(res.stable)
    assert res.stages[:3] == ["newton", "certify", "escape"]
    shortening = 1.0 - model.positions(res.q)[0, -1, 0].item()
    assert shortening == pytest.approx(elastica_shortening(1.5), rel=0.02)


def test_pinned_column_at_four_euler_loads_from_the_first_mode_ends_stable():
    """At 4 P_cr the first-mode shape is a saddle of this twist-free model (two
    negative eigenvalues, out of plane and in plane); L-BFGS stops on it, the
    certificate says so, and the escape ends on a certified minimum."""
    model = rod(32, 4 * PI2, tb.Pinned(1e3))
    q0 = first_mode(model)
    stuck = tb.minimize(model, q0, method="lbfgs", gtol=1e-7, escape=False)
    assert stuck.status == "saddle"
    res = tb.minimize(model, q0, method="lbfgs", gtol=1e-7)
    assert res.status == "converged" and bool(res.stable)
    assert res.energy.item() < stuck.energy.item()
    dense = torch.linalg.eigvalsh(tb.stability.HessianOperator(model, res.q).dense())[0].item()
    assert dense > -1e-6


def test_auto_plan_rules():
    filament = rod(64, 1.0, tb.Pinned(1e3))
    assert minimize_module.auto_plan(filament, 1e-8) == [("newton", 1e-8)]
    assert minimize_module.auto_plan(rod(128, 1.0, tb.Pinned(1e3)), 1e-8) == [("newton_krylov", 1e-8)]
    big = tb.Model(tb.AxisymmetricLattice(3, 8, 8, 1.4), [tb.Bending(0.01, 0.1), tb.Springs(0.07)])
    asm = HessianAssembler(big)
    assert asm.num_products * asm.N > minimize_module.NEWTON_WORK
    assert minimize_module.auto_plan(big, 1e-4) == [("newton_krylov", 1e-4)]
    res = tb.minimize(filament, filament.initial_state(0), gtol=1e-8)
    assert res.method == "auto" and res.stages[0] == "newton"
    res = tb.minimize(big, big.initial_state(0), gtol=1e-8)
    assert res.stages == ["newton_krylov", "certify"] and res.status == "converged"


def test_newton_float32_reaches_the_float64_minimum():
    m64 = bundle("axisymmetric")
    r64 = tb.minimize(m64, m64.initial_state(0), method="newton", gtol=1e-10)
    m32 = bundle("axisymmetric", dtype=torch.float32)
    r32 = tb.minimize(m32, m64.initial_state(0).float(), method="newton", gtol=3e-6, certify=False)
    x64 = m64.positions(r64.q)
    x32 = m32.positions(r32.q).double()
    assert (x64 - x32).abs().max().item() < 1e-4, r32.message


def test_newton_batch_equals_loop():
    model = rod(12, torch.tensor([1.2, 1.5]) * PI2, tb.Pinned(1e3))
    q0 = model.initial_state([0, 1])
    res = tb.minimize(model, q0, method="newton", gtol=1e-9)
    assert res.status == ["converged", "converged"]
    for s in range(2):
        one = tb.minimize(model.select(s), q0[s], method="newton", gtol=1e-9)
        torch.testing.assert_close(res.q[s], one.q, atol=1e-7, rtol=0)


def test_minimize_accepts_numpy_scalars_any_layout_and_refuses_bad_types():
    model = rod(8, 0.5 * PI2, tb.Pinned(1e3))
    q0 = model.initial_state(0)
    perm = q0.permute(2, 1, 0).contiguous().permute(2, 1, 0)  # same values, permuted strides
    assert not perm.is_contiguous()
    r = tb.minimize(model, perm, method="lbfgs", gtol=np.float32(1e-6), max_iter=np.int64(500))
    assert bool(r.converged)
    r = tb.minimize(model, np.asfortranarray(q0.numpy()), method="lbfgs", gtol=1e-6)
    assert bool(r.converged)
    with pytest.raises(TypeError, match="gtol must be a number, got True"):
        tb.minimize(model, q0, gtol=True)
    with pytest.raises(TypeError, match="certify must be True or False"):
        tb.minimize(model, q0, certify="yes")
    with pytest.raises(ValueError, match="empty batch"):
        tb.minimize(model, q0[None][:0])
    with pytest.raises(ValueError, match="method must be one of"):
        tb.minimize(model, q0, method="bfgs")


def test_minimize_implicit_attaches_the_minimum_to_the_coefficients():
    """d(mean end position)/dN_x of a small bundle from implicit=True equals a
    central difference of two re-solves; a saddle is refused."""
    def build(nx):
        lat = tb.AxisymmetricLattice(3, 8, 3, 1.4)
        return tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.07), tb.NonOverlap(1e-3, 4.0), tb.AxialLoad(nx)],
                        boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])

    def measure(model, q):
        return model.positions(q)[..., -1, 0].mean()

    nx = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    model = build(nx)
    res = tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-11, implicit=True)
    (d,) = torch.autograd.grad(measure(model, res.q), nx)
    h = 1e-4
    up = tb.minimize(build(0.3 + h), res.q.detach(), method="newton", gtol=1e-12).q
    dn = tb.minimize(build(0.3 - h), res.q.detach(), method="newton", gtol=1e-12).q
    fd = (measure(model, up) - measure(model, dn)) / (2 * h)
    assert d.item() == pytest.approx(fd.item(), rel=1e-5)
    column = rod(12, torch.tensor(1.5 * PI2, requires_grad=True), tb.Pinned(1e3))
    with pytest.raises(tb.NotAMinimumError, match="certified minimum"):
        tb.minimize(column, column.reference_state(), method="newton", gtol=1e-8, escape=False, implicit=True)
