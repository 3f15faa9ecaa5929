"""Solvers, and the physics of a single filament against known results."""
import math

import numpy as np
import pytest
import scipy.optimize
import torch
from scipy.special import ellipe, ellipk

import torchbundle as tb

B, L = 1.0, 1.0
P_EULER = math.pi ** 2 * B / L ** 2


def elastica_shortening(ratio):
    """Pinned elastica: P/P_cr = 4K(k)²/π², Δ/L = 2(1 - E(k)/K(k)), m = k²."""
    m = scipy.optimize.brentq(lambda m: 4 * ellipk(m) ** 2 / math.pi ** 2 - ratio, 1e-12, 0.999)
    return 2 * (1 - ellipe(m) / ellipk(m))


def rod(n, load, boundary):
    lat = tb.CartesianLattice(1, 1, n, L)
    return tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(load)], boundary=boundary)


def shortening(model, q):
    return (L - model.positions(q)[0, -1, 0].item()) / L


def critical_load(model):
    """At q = 0 the axial load adds -P r to every diagonal entry of the
    Hessian, so P_cr = λ_min(H without the load) / r (dense: tiny models only)."""
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    H = torch.autograd.functional.hessian(lambda v: model.energy(v.reshape(q.shape)), q.flatten())
    return torch.linalg.eigvalsh(H)[0].item() / model.lattice.r


@pytest.mark.parametrize("method", ["lbfgs", "scipy"])
def test_below_euler_load_stays_straight(method):
    model = rod(32, 0.9 * P_EULER, tb.Pinned(1e4))
    res = tb.minimize(model, model.initial_state(0), method=method, gtol=1e-7)
    assert bool(res.converged)
    assert res.q.abs().max().item() < 1e-5
    assert shortening(model, res.q) < 1e-9


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
def test_above_euler_load_buckles_like_the_elastica(method):
    model = rod(64, 1.1 * P_EULER, tb.Pinned(1e4))
    res = tb.minimize(model, model.initial_state(0), method=method, gtol=1e-7)
    assert bool(res.converged), res.message
    exact = elastica_shortening(1.1)
    assert shortening(model, res.q) == pytest.approx(exact, rel=0.01)


def test_pinned_euler_load_converges_as_n_squared():
    errs = []
    for n in (8, 16, 32):
        pcr = critical_load(rod(n, 0.0, tb.Pinned(1e8)))
        errs.append(abs(pcr / P_EULER - 1))
    assert errs[-1] < 2e-3
    order = np.log2(errs[1] / errs[2])
    assert 1.8 < order < 2.2


def test_clamped_joint_and_pinned_converges_to_four_pi_squared_as_n_squared():
    target = 4 * P_EULER
    errs = []
    for n in (8, 16, 32):
        errs.append(abs(critical_load(rod(n, 0.0, [tb.ClampedJoint(), tb.Pinned(1e8)])) / target - 1))
    assert errs[-1] < 5e-3
    assert 1.8 < np.log2(errs[1] / errs[2]) < 2.2


def test_thesis_clamp_converges_to_clamped_length():
    """The thesis clamp makes the end edges rigid: P_cr -> 4π²B/(L-r)², O(1/n) from 4π²B/L²."""
    errs_cont, errs_lr = [], []
    for n in (8, 16, 32):
        pcr = critical_load(rod(n, 0.0, [tb.Clamped(1e8), tb.Pinned(1e8)]))
        r = L / n
        errs_cont.append(abs(pcr / (4 * P_EULER) - 1))
        errs_lr.append(abs(pcr / (4 * math.pi ** 2 * B / (L - r) ** 2) - 1))
    assert errs_lr[-1] < 5e-3
    assert 0.8 < np.log2(errs_cont[1] / errs_cont[2]) < 1.3


def assert_falls_monotonically(history, final):
    """``history`` (accepted energies in order) never rises by more than
    rounding, has more than 5 entries, and ends at ``final``."""
    h = np.asarray(history, dtype=np.float64)
    assert h.ndim == 1 and len(h) > 5, h.shape
    rises = np.flatnonzero(np.diff(h) > 1e-12 * np.abs(h[:-1]))
    assert rises.size == 0, f"energy rose at step {rises[0] + 1}: {h[rises[0]]!r} -> {h[rises[0] + 1]!r}"
    assert h[-1] == pytest.approx(final, rel=1e-12)


def test_energy_falls_monotonically():
    """Every solver's history of accepted energies, for one state and for
    each scene of a batch of two (a list of per-scene lists)."""
    model = rod(32, 1.3 * P_EULER, tb.Pinned(1e3))
    for method in ("lbfgs", "scipy", "batched"):
        res = tb.minimize(model, model.initial_state(1), method=method, gtol=1e-6)
        assert_falls_monotonically(res.history, model.energy(res.q).item())
    res = tb.minimize(model, model.initial_state([1, 2]), method="batched", gtol=1e-6)
    assert len(res.history) == 2
    for s in range(2):
        assert_falls_monotonically(res.history[s], model.energy(res.q[s]).item())


def test_the_monotonic_check_can_fail():
    """The check above is not vacuous: a rise, a short or a 2-D history, and a
    last entry that is not the final energy each fail it."""
    good = [5.0, 4.0, 3.0, 2.5, 2.0, 1.9, 1.8]
    assert_falls_monotonically(good, 1.8)
    for bad, final in ((good[:3] + [3.5] + good[3:], 1.8), (good[:4], 2.5), ([good, good], 1.8), (good, 1.7)):
        with pytest.raises(AssertionError):
            assert_falls_monotonically(bad, final)


def test_both_solvers_reach_the_same_minimum_on_a_small_bundle():
    lat = tb.AxisymmetricLattice(2, 5, 8, 4.0)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.1), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.2),
                           tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])
    q0 = model.initial_state(0)
    a = tb.minimize(model, q0, method="lbfgs", gtol=1e-7)
    b = tb.minimize(model, q0, method="scipy", gtol=1e-7)
    assert bool(a.converged) and bool(b.converged)
    assert a.energy.item() == pytest.approx(b.energy.item(), rel=1e-9)
    assert (model.positions(a.q) - model.positions(b.q)).abs().max().item() < 1e-4


def test_batched_solve_matches_sequential():
    lat = tb.CartesianLattice(1, 1, 16, L)
    loads = torch.tensor([0.5, 1.2, 1.5], dtype=torch.float64) * P_EULER
    model = tb.Model(lat, [tb.Bending(B, B), tb.AxialLoad(loads)], boundary=tb.Pinned(1e3))
    q0 = model.initial_state([0, 1, 2])
    res = tb.minimize(model, q0, method="lbfgs", gtol=1e-7)
    assert res.q.shape == q0.shape and res.energy.shape == (3,) and res.converged.all()
    for s in range(3):
        single = tb.minimize(model.select(s), q0[s], method="scipy", gtol=1e-7)
        assert res.energy[s].item() == pytest.approx(single.energy.item(), rel=1e-8)


def test_scipy_bridge_with_other_methods():
    model = rod(16, 1.2 * P_EULER, tb.Pinned(1e3))
    fun = tb.scipy_objective(model)
    x0 = model.initial_state(0).numpy().ravel()
    f, g = fun(x0)
    assert isinstance(f, float) and g.shape == x0.shape and g.dtype == np.float64
    out = scipy.optimize.minimize(fun, x0, jac=True, method="trust-krylov", hessp=tb.scipy_hessp(model),
                                  options=dict(gtol=1e-6))
    assert out.success
    ref = tb.minimize(model, model.initial_state(0), method="scipy", gtol=1e-8)
    assert out.fun == pytest.approx(ref.energy.item(), rel=1e-8)


def test_joint_coordinates_are_a_change_of_variables_with_its_adjoint_gradient():
    from torchbundle.solvers.scipy_bridge import edges_to_joints, joint_gradient, joints_to_edges

    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 3, 7))
    np.testing.assert_allclose(joints_to_edges(edges_to_joints(q)), q, rtol=0, atol=1e-15)
    np.testing.assert_allclose(edges_to_joints(q)[..., 1:], q[..., 1:] - q[..., :-1], rtol=0, atol=0)
    # dE/dz by autograd through q = cumsum(z) equals joint_gradient(dE/dq)
    model = rod(12, 1.2 * P_EULER, tb.Pinned(1e3))
    z = torch.as_tensor(edges_to_joints(model.initial_state(3).numpy())).requires_grad_(True)
    model.energy(torch.cumsum(z, dim=-1)).backward()
    _, g = model.energy_and_grad(torch.cumsum(z.detach(), dim=-1))
    np.testing.assert_allclose(joint_gradient(g.numpy()), z.grad.numpy(), rtol=1e-12, atol=1e-12)


def test_joint_coordinates_reach_the_same_elastica_in_fewer_evaluations():
    """Bending is diagonal in the joint turns, so the pinned column at 1.1·P_cr
    takes far fewer L-BFGS evaluations (benchmarks: ~130 against ~320 at
    n = 64; here, the energy reached in 100 iterations), to the same minimum and the same convergence test. At gtol 1e-7
    SciPy's line search stops first in joint coordinates (seed 0), so this
    also checks that such a stop finishes in the edge angles."""
    model = rod(64, 1.1 * P_EULER, tb.Pinned(1e3))
    q0 = model.initial_state(0)
    edges = tb.minimize(model, q0, method="scipy", gtol=1e-7)
    joints = tb.minimize(model, q0, method="scipy", gtol=1e-7, coordinates="joints")
    assert bool(edges.converged) and bool(joints.converged), joints.message
    assert joints.grad_rms.item() <= 1e-7
    # the energy is the work relative to the straight state, a small difference: compare it on the
    # scale of the load's work N_x L (what rel=1e-10 of the absolute energy N_x (L - δ) was)
    assert joints.energy.item() == pytest.approx(edges.energy.item(), abs=1e-10 * 1.1 * P_EULER * L)
    # two stops at gtol 1e-7 on a flat minimum (1.1 P_cr): measured 1.4e-6 apart since the energy is
    # relative to the straight state (the constant N_x L changed L-BFGS's rounding, 1e-6 before)
    assert shortening(model, joints.q) == pytest.approx(shortening(model, edges.q), rel=5e-6)
    assert shortening(model, joints.q) == pytest.approx(elastica_shortening(1.1), rel=0.01)
    # fewer evaluations, counted by an iteration budget: the counts to gtol 1e-7 move with rounding
    # (1e-9 changes of q0 gave 154-212 in joints, 358-431 in edges; another CPU gave 255 against 404), while
    # after 100 iterations joints are within 2e-8 of the minimum and edges still 2e-2 above it
    budget = dict(method="scipy", gtol=1e-12, max_iter=100)
    gap = {c: tb.minimize(model, q0, coordinates=c, **budget).energy.item() - joints.energy.item()
           for c in ("edges", "joints")}
    scale = 1.1 * P_EULER * L
    assert gap["joints"] < 1e-6 * scale and gap["edges"] > 1e-3 * scale, gap


def test_joint_coordinates_for_a_batch_of_loads():
    loads = torch.tensor([0.5, 1.3], dtype=torch.float64) * P_EULER
    model = tb.Model(tb.CartesianLattice(1, 1, 16, L), [tb.Bending(B, B), tb.AxialLoad(loads)],
                     boundary=tb.Pinned(1e3))
    q0 = model.initial_state([0, 1])
    res = tb.minimize(model, q0, method="scipy", gtol=1e-7, coordinates="joints")
    ref = tb.minimize(model, q0, method="scipy", gtol=1e-7)
    assert res.converged.all() and res.q.shape == q0.shape
    # relative energies (zero when straight, the 0.5 P_cr scene): on the scale of the load's work
    torch.testing.assert_close(res.energy, ref.energy, rtol=0, atol=1e-10 * float(loads.max()) * L)


def test_limits_return_best_state_not_converged():
    model = rod(32, 1.3 * P_EULER, tb.Pinned(1e3))
    q0 = model.initial_state(0)
    e0 = model.energy(q0).item()
    for method in ("lbfgs", "scipy", "batched"):
        res = tb.minimize(model, q0, method=method, gtol=1e-10, max_iter=5)
        assert not bool(res.converged)
        assert "max_iter" in res.message or "stopped" in res.message
        assert res.energy.item() < e0
        assert torch.isfinite(res.q).all()


# Bad-input tests (sizes, coefficients, assembly, states, solver arguments) live in tests/test_bad_input.py.



# -- converged means gradient RMS <= gtol, for every method -------------------------------------
def rms_of_gradient(model, q):
    """The gradient RMS over all angles of each scene, from autograd here (not the solver's own)."""
    q = q.detach().clone().requires_grad_(True)
    (g,) = torch.autograd.grad(model.energy(q).sum(), q)
    return g.pow(2).mean((-1, -2, -3)).sqrt()


@pytest.mark.parametrize("method", tb.solvers.METHODS)
@pytest.mark.parametrize("gtol", [1e-4, 1e-7])
def test_converged_means_gradient_rms_at_most_gtol(method, gtol):
    """``res.converged`` implies ``grad_rms <= gtol`` at the returned state, reported and recomputed.
    A stop test loose by 10x (``<= 10 gtol``) passed the suite before (issue 23 item 21): here
    each method solves the buckling column from four starts, so some solve crosses the window
    (gtol, 10 gtol] on its way down."""
    model = rod(12, 1.3 * P_EULER, tb.Pinned(100.0))
    res = tb.minimize(model, model.initial_state([0, 1, 2, 3], amplitude=0.2), method=method, gtol=gtol,
                      max_iter=5000)
    assert bool(res.converged.all()), res.message
    assert bool((res.grad_rms <= gtol).all()), (res.grad_rms, gtol)
    assert bool((rms_of_gradient(model, res.q) <= gtol * (1 + 1e-9)).all())
