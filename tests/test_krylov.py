"""The matrix-free solver (issue 21): the per-filament blocks against direct
probing, Newton-Krylov against Newton, the matrix-free certificate against
dense eigenvalues, a saddle caught at large N, the limits, batch = loop."""
import math
import time

import pytest
import torch

import torchbundle as tb
from torchbundle.solvers.certify import EIG_RTOL, LOBPCG_RTOL, certify, certify_matrix_free
from torchbundle.solvers.hessian import distance1_colouring, filament_graph
from torchbundle.solvers.operators import BlockPreconditioner, HessianOperator, lifted_blocks, lowest_eigenpair

PI2 = math.pi ** 2


def bundle(kind="axisymmetric", n=6, scaling="per_length", cut="achiral", rotation=0.0):
    if kind == "axisymmetric":
        lat = tb.AxisymmetricLattice(3, 8, n, 1.4)
        loads = [tb.AxialLoad(0.3), tb.RadialPinchLoad(0.05)] + ([tb.RotationLoad(rotation)] if rotation else [])
    else:
        lat = tb.CartesianLattice(4, 4, n, 1.4)
        loads = [tb.AxialLoad(0.3), tb.PinchLoad(0.05, 0.0)]
    terms = [tb.Bending(0.01, 0.1), tb.Springs(0.15, 0.03), tb.NonOverlap(0.1, 4.0, cut=cut)] + loads
    return tb.Model(lat, terms, boundary=[tb.ClampedJoint(), tb.Pinned(100.0)], scaling=scaling)


def rod(n, load, c3=1e4, L=1.0):
    lat = tb.CartesianLattice(1, 1, n, L)
    return tb.Model(lat, [tb.Bending(1.0, 1.0), tb.AxialLoad(load)], boundary=tb.Pinned(c3))


@pytest.mark.parametrize("kind,scaling,cut", [("axisymmetric", "per_length", "achiral"),
                                              ("axisymmetric", "thesis", "thesis"),
                                              ("cartesian", "per_length", "achiral")])
def test_lifted_blocks_equal_the_directly_probed_blocks(kind, scaling, cut):
    model = bundle(kind, n=7, scaling=scaling, cut=cut, rotation=0.02)
    q = model.initial_state(3, 0.3)
    prec = BlockPreconditioner(model)
    direct = prec.blocks(q)
    lifted, products = lifted_blocks(model, q, prec.colour)
    assert products == prec.colours * 8 * 3 + 1
    assert float((lifted - direct).abs().max()) <= 1e-12 * float(direct.abs().max())


def test_lifted_blocks_in_chunks_of_filaments_equal_them_in_one(monkeypatch):
    import torchbundle.solvers.operators as operators

    model = bundle("axisymmetric", n=7)
    q = model.initial_state(3, 0.3)
    prec = BlockPreconditioner(model)
    whole, _ = lifted_blocks(model, q, prec.colour)
    monkeypatch.setattr(operators, "CONGRUENCE_MEMORY", 1)  # one filament a chunk
    chunked, _ = lifted_blocks(model, q, prec.colour)
    torch.testing.assert_close(chunked, whole, rtol=0, atol=1e-14 * float(whole.abs().max()))


def test_blocks_are_the_diagonal_blocks_of_the_dense_hessian():
    model = bundle("cartesian", n=4)
    q = model.initial_state(1, 0.2)
    H = HessianOperator(model, q).dense()
    F, n = model.lattice.num_filaments, model.lattice.n
    B = BlockPreconditioner(model).blocks(q)
    for f in (0, 5, F - 1):
        idx = torch.tensor([a * F * n + f * n + k for a in range(2) for k in range(n)])
        torch.testing.assert_close(B[f], H[idx][:, idx], rtol=0, atol=1e-12 * float(H.abs().max()))


def test_colouring_separates_neighbours():
    lat = tb.HexagonalLattice(4, 3, 1.0)
    adj = filament_graph(lat)
    colour = distance1_colouring(adj)
    assert all(colour[f] != colour[g] for f in range(len(adj)) for g in adj[f])


class NonLocalTangents(tb.EnergyTerm):
    """Couples the first and the last tangent of every filament: beyond the lifted band."""
    name = "ends_coupled"

    def __init__(self, c=1.0):
        super().__init__()
        self.coefficient("c", c, nonnegative=True)

    def energy(self, geom):
        return self.c * ((geom.tc[..., 0] * geom.tc[..., -1]).sum(-2) ** 2).sum(-1)


def test_a_term_beyond_the_band_falls_back_to_direct_blocks():
    base = bundle("cartesian", n=16)
    model = tb.Model(base.lattice, list(base.terms) + [NonLocalTangents(0.5)])
    q = model.initial_state(2, 0.2)
    prec = BlockPreconditioner(model)
    assert prec.lifted  # n = 16: lifted would take fewer products
    prec.update(q)
    assert prec._lifted_ok is False and not prec.lifted
    w = torch.linalg.eigvalsh(prec.blocks(q))
    assert float(prec._w.min()) == pytest.approx(float(w.min()), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("kind", ["axisymmetric", "cartesian"])
def test_newton_krylov_reaches_newtons_minimum(kind):
    model = bundle(kind, n=6)
    q0 = model.initial_state(0)
    ref = tb.minimize(model, q0, method="newton", gtol=1e-10)
    res = tb.minimize(model, q0, method="newton_krylov", gtol=1e-10)
    assert res.status == ref.status == "converged"
    assert float(res.grad_rms) <= 1e-10
    assert abs(float(res.energy) - float(ref.energy)) <= 1e-10 * max(1.0, abs(float(ref.energy)))
    assert res.stages == ["newton_krylov", "certify"]


@pytest.mark.parametrize("gtol", [1e-6, 1e-9])
def test_converged_means_below_gtol(gtol):
    model = bundle("axisymmetric", n=5)
    res = tb.minimize(model, model.initial_state(4), method="newton_krylov", gtol=gtol)
    assert bool(res.converged) and float(res.grad_rms) <= gtol


def test_matrix_free_certificate_agrees_with_the_dense_eigenvalue():
    model = bundle("axisymmetric", n=5)
    res = tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-10)
    ref = float(torch.linalg.eigvalsh(HessianOperator(model, res.q).dense())[0])
    cert = certify_matrix_free(model, res.q)
    assert cert.stable
    assert cert.min_eigenvalue >= ref - 1e-12  # a Rayleigh quotient: never below the lowest eigenvalue
    assert abs(cert.min_eigenvalue - ref) <= cert.residual  # some eigenvalue lies within the residual
    assert cert.min_eigenvalue == pytest.approx(ref, rel=1e-4)
    assert cert.residual is not None and cert.residual <= 10 * LOBPCG_RTOL * cert.tol / EIG_RTOL


def test_matrix_free_certificate_counts_a_shifted_eigenvalue_on_the_right_side_of_tol():
    """The decision at its edge: the straight pinned column at the load that puts its
    lowest eigenvalue at -2 tol is a saddle, and the one that puts it at +0.5 tol is stable."""
    n = 24
    r = 1.0 / n
    base = rod(n, 0.0)
    lam0 = float(lowest_eigenpair(HessianOperator(base, base.reference_state()), None, tol=1e-10)[0])
    # at q = 0 the axial load shifts every eigenvalue by -P r exactly (tb.stability's docstring)
    tol = certify_matrix_free(base, base.reference_state()).tol
    for shift, stable in ((-2.0, False), (0.5, True)):
        load = (lam0 - shift * tol) / r
        model = rod(n, load)
        cert = certify_matrix_free(model, model.reference_state(), rtol=1e-10)
        assert cert.stable is stable, (shift, cert.min_eigenvalue, cert.tol)


def test_a_saddle_is_caught_at_large_n():
    """The straight pinned column at 1.5 P_cr, n = 256 (512 unknowns), matrix-free:
    lowest eigenvalue (P_cr - P) r to O(1/n^2)."""
    n = 256
    model = rod(n, 1.5 * PI2)
    q = model.reference_state()
    cert = certify(model, q, matrix_free=True)
    assert not cert.stable
    assert cert.min_eigenvalue == pytest.approx(-0.5 * PI2 / n, rel=0.02)
    assert "LOBPCG" in cert.how


def test_a_bundle_saddle_is_caught_matrix_free():
    """The straight axisymmetric bundle under an axial load far above its first buckling load."""
    lat = tb.AxisymmetricLattice(3, 8, 24, 1.4)
    model = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.15, 0.03), tb.AxialLoad(3.0)],
                     boundary=[tb.ClampedJoint(), tb.Pinned(100.0)])
    q = model.reference_state()
    assert float(model.energy_and_grad(q)[1].abs().max()) < 1e-12  # straight is an equilibrium
    cert = certify(model, q, matrix_free=True)
    assert not cert.stable and cert.min_eigenvalue < -cert.tol


def test_newton_krylov_escapes_a_saddle_to_the_elastica():
    n = 32
    model = rod(n, 1.5 * PI2, c3=1e3)
    q0 = model.reference_state()
    q0[0, 0] = 1e-3 * torch.cos(math.pi * (torch.arange(n, dtype=torch.float64) + 0.5) / n)
    res = tb.minimize(model, q0, method="newton_krylov", gtol=1e-9)
    assert res.status == "converged" and bool(res.stable)
    x = model.positions(res.q)
    assert float(x[0, -1, 0]) < 0.9  # buckled: the end has moved in


def test_time_limit_holds_inside_a_step():
    lat = tb.AxisymmetricLattice(5, 15, 48, 1.15)
    model = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.15, 0.03), tb.NonOverlap(0.1, 4.0),
                           tb.AxialLoad(0.5), tb.RadialPinchLoad(0.02)],
                     boundary=[tb.ClampedJoint(), tb.Pinned(100.0)])
    limit = 1.5
    t = time.perf_counter()
    res = tb.minimize(model, model.initial_state(0), method="newton_krylov", gtol=1e-12, time_limit=limit)
    wall = time.perf_counter() - t
    assert res.status == "not_converged"
    assert "time_limit" in res.message
    assert wall <= 1.1 * limit + 0.5  # one product past the limit, and the result's energies


def test_time_limit_holds_inside_the_assembled_newtons_assembly():
    lat = tb.AxisymmetricLattice(5, 15, 24, 1.15)
    model = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.15, 0.03), tb.NonOverlap(0.1, 4.0),
                           tb.AxialLoad(0.5)], boundary=[tb.ClampedJoint(), tb.Pinned(100.0)])
    limit = 1.0
    t = time.perf_counter()
    res = tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-12, time_limit=limit)
    wall = time.perf_counter() - t
    assert res.status == "not_converged" and "time_limit" in res.message
    assert wall <= 1.1 * limit + 0.5


def test_memory_limit_stops_with_a_clear_status():
    model = bundle("axisymmetric", n=6)
    res = tb.minimize(model, model.initial_state(0), method="newton_krylov", gtol=1e-10, memory_limit=1.0)
    assert res.status == "not_converged"
    assert "memory_limit" in res.message
    assert res.peak_memory is None or res.peak_memory > 0


def test_bad_memory_limit_is_refused():
    model = bundle("axisymmetric", n=4)
    with pytest.raises(ValueError, match="memory_limit must be >= 0 bytes"):
        tb.minimize(model, model.initial_state(0), memory_limit=-1)
    with pytest.raises(TypeError, match="memory_limit must be a number of bytes or None"):
        tb.minimize(model, model.initial_state(0), memory_limit="8GB")


def test_certify_false_is_converged_uncertified():
    model = bundle("axisymmetric", n=4)
    res = tb.minimize(model, model.initial_state(0), method="newton_krylov", gtol=1e-8, certify=False)
    assert res.status == "converged_uncertified" and res.stable is None


def test_batch_equals_loop():
    model = bundle("axisymmetric", n=5)
    q0 = model.initial_state([0, 1])
    batch = tb.minimize(model, q0, method="newton_krylov", gtol=1e-9)
    for s in range(2):
        one = tb.minimize(model, q0[s], method="newton_krylov", gtol=1e-9)
        assert torch.equal(one.q, batch.q[s])
        assert batch.status[s] == one.status


def test_runs_on_the_models_device():
    model = bundle("axisymmetric", n=5).to(device=torch.device("cpu"))
    res = tb.minimize(model, model.initial_state(0), method="newton_krylov", gtol=1e-8)
    assert res.q.device == model.device and res.status == "converged"


def test_peak_memory_is_reported():
    model = bundle("axisymmetric", n=4)
    res = tb.minimize(model, model.initial_state(0), gtol=1e-8)
    assert res.peak_memory is not None and res.peak_memory > 10 * 2 ** 20
