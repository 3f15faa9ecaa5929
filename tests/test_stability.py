"""Numerical stability: small angles in float32, folds, inverted tetrahedra,
the chart's poles, the bundle axis, extreme parameters, random states
(hypothesis), and a solver that never loses work (issue 6).

Every bound below was measured on this machine (2-core CPU, torch 2.13.0);
the measured value is in a comment beside the assertion.
"""
import itertools
import math
import time

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchbundle as tb
from torchbundle.energy.base import zero_energy
from torchbundle.energy.loads import radial_distance
from torchbundle.energy.non_overlap import penalty
from torchbundle.geometry import half_angle_ratio

F64, F32 = torch.float64, torch.float32
P_EULER = math.pi ** 2  # pinned Euler load of a filament with B = L = 1


def rel(a, b):
    return abs(float(a) - float(b)) / abs(float(b))


def rod(n=16, load=0.0, b=1.0, boundary=None, dtype=F64, extra=()):
    lat = tb.CartesianLattice(1, 1, n, 1.0)
    boundary = tb.Pinned(1e3) if boundary is None else boundary
    return tb.Model(lat, [tb.Bending(b, b), tb.AxialLoad(load), *extra], boundary=boundary, dtype=dtype)


def flat(history):
    """The energies of a history: a list, or a list of per-scene lists."""
    for h in history:
        if isinstance(h, (list, tuple)):
            yield from flat(h)
        else:
            yield float(h)


def assert_clean_outcome(res, model, time_limit=None):
    """A solve either converged or says why not; its state is always finite
    and is the state whose energy it reports."""
    assert torch.isfinite(res.q).all(), res
    assert torch.isfinite(res.energy).all(), res
    assert all(math.isfinite(h) for h in flat(res.history)), "history holds a non-finite energy"
    if not bool(torch.as_tensor(res.converged).all()):
        assert res.message and "converged" not in res.message.split(";")[0].split(":")[0], res.message
    e = model.energy(res.q)
    assert torch.allclose(e, res.energy.to(e.dtype), rtol=1e-10 if e.dtype == F64 else 1e-5, atol=0), (e, res.energy)
    if time_limit is not None:
        assert res.wall_time < time_limit + 5.0  # one iteration's slack beyond the limit, on a loaded machine


# ---------------------------------------------------------------------------
# Small angles in float32
# ---------------------------------------------------------------------------

def naive_bending(q, r):
    """docs/model.md §3 bending with the cancelling form ``1 - p`` (what not to do)."""
    t = tb.tangents(q)
    p = (t[..., :-1, :] * t[..., 1:, :]).sum(-1)
    return (2.0 / r) * ((1 - p) / (1 + p)).sum()


def vector_bending(q, r):
    """docs/model.md §3's cancellation-free vector form ``|t - t'|² / |t + t'|²``."""
    t = tb.tangents(q)
    dm, dp = t[..., :-1, :] - t[..., 1:, :], t[..., :-1, :] + t[..., 1:, :]
    return (2.0 / r) * ((dm * dm).sum(-1) / (dp * dp).sum(-1)).sum()


@pytest.mark.parametrize("angle", [1e-4, 1e-3, 1e-2])
def test_float32_bending_keeps_full_precision_at_small_angles(angle):
    n = 16
    gen = torch.Generator().manual_seed(0)
    q32 = ((torch.rand(2, 1, n, generator=gen, dtype=F64) * 2 - 1) * angle).float()
    m64, m32 = rod(n, boundary=[]), rod(n, boundary=[], dtype=F32)  # bending only (the load is 0)
    # The float64 energy of the same (float32-rounded) angles is the exact answer.
    e64, g64 = m64.energy_and_grad(q32.double())
    e32, g32 = m32.energy_and_grad(q32)
    assert rel(e32, e64) < 1e-4  # measured 7e-8, 4e-8, 2e-10 at 1e-4, 1e-3, 1e-2
    assert ((g32.double() - g64).norm() / g64.norm()).item() < 1e-4  # measured 3e-8, 6e-8, 6e-8
    r = m32.lattice.r
    assert rel(vector_bending(q32, r), e64) < 1e-4  # measured 7e-8, 3e-8, 9e-8
    naive = naive_bending(q32, r)
    if angle == 1e-4:
        # 1 - p rounds to 0 in float32 (ulp 6e-8 > angle²/2 = 5e-9): every joint is lost.
        assert rel(naive, e64) > 1e-2  # measured 1.0
        # (Its autograd gradient is accurate, 3e-8: d(1 - p)/dq = -dp/dq does not cancel.)
    elif angle == 1e-3:
        assert rel(naive, e64) > 1e-2  # measured 7e-2


# ---------------------------------------------------------------------------
# Near a fold, p -> -1
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [F64, F32])
@pytest.mark.parametrize("gap", [0.3, 1e-3, 1e-5, 1e-9, 0.0])
@pytest.mark.parametrize("angle", [0, 1])
def test_fold_energy_and_gradient_are_finite(dtype, gap, angle):
    """A joint folded back to within ``gap`` of π (in θ or φ): the energy is
    huge but finite and the gradient finite (the clamp of ``1 + p`` in
    float32; in float64 the chord form stays exact down to π's rounding)."""
    model = rod(4, boundary=[], dtype=dtype)
    q = torch.zeros(2, 1, 4, dtype=dtype)
    q[angle, 0, 2:] = math.pi - gap
    e, g = model.energy_and_grad(q)
    assert torch.isfinite(e) and torch.isfinite(g).all()
    if dtype == F64 and 0 < gap <= 1e-3:
        # float64 bends by docs/model.md's |t-t'|²/|t+t'|² (chord_ratio), exact to rounding at a fold:
        # (2B/r) cot²(gap/2) = 8 cot²(gap/2), 3.2e19 at gap 1e-9
        assert e.item() == pytest.approx(8 / math.tan(gap / 2) ** 2, rel=1e-6)
    if gap <= 1e-9:
        # float64, gap 0: |t+t'| is π's rounding, 1.2e-16: 8·4/1.5e-32 = 2e33;
        # float32 (haversine, 1 + p clamped at 1e-30): 8/1e-30 * 2 = 1.6e31
        assert e.item() > (1e19 if dtype == F64 else 1e30)
    if gap == 0.3:
        assert e.item() == pytest.approx(8 * math.tan((math.pi - 0.3) / 2) ** 2, rel=1e-5)


class FoldProbe(tb.EnergyTerm):
    """Adds nothing; records the largest ``(1-p)/(1+p)`` of every state evaluated."""

    name = "fold_probe"

    def __init__(self):
        super().__init__()
        self.seen = []

    def energy(self, geom):
        th, ph = geom.theta.detach(), geom.phi.detach()
        self.seen.append(float(half_angle_ratio(th[..., :-1], ph[..., :-1], th[..., 1:], ph[..., 1:]).max()))
        return zero_energy(geom)  # zero, and still a function of q (Model checks every term's gradient path)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_solve_recovers_from_a_near_fold_start(method, dtype):
    """Half the filament folded back to 0.01 rad from π, in tension: the first
    steps see (1-p)/(1+p) = 4e4 and a gradient of 1.3e8, the solve unfolds it to
    the straight minimum and never stores a non-finite state."""
    probe = FoldProbe()
    model = rod(8, load=-1.0, boundary=tb.Pinned(10.0), dtype=dtype, extra=[probe])
    probe.seen.clear()  # the states of the Model's one check of each term at construction
    q0 = torch.zeros(2, 1, 8, dtype=dtype)
    q0[0, 0, 4:] = math.pi - 1e-2
    res = tb.minimize(model, q0, method=method, gtol=1e-6 if dtype == F64 else 1e-3)
    assert bool(res.converged), res
    assert probe.seen[0] > 3e4  # measured 4.0e4
    assert_clean_outcome(res, model)
    # straight along +x: the reference state, energy 0 (the load's work is relative to it)
    assert res.energy.item() == pytest.approx(0.0, abs=1e-5)
    assert model.positions(res.q)[0, -1, 0].item() == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_solve_recovers_from_a_fold_within_1e6(method, dtype):
    """Folded to 1e-6 rad from π: (1-p)/(1+p) = 4e12 (float32: 2e30 at the
    clamp), gradient 1.3e20 at the start (float64). torch's L-BFGS used to stall at
    E = 55.8 (a curvature pair from the first step left it taking steps too
    small to count) and SciPy in float32 at E = 26.5; both now restart from
    their best state with an empty memory and converge."""
    probe = FoldProbe()
    model = rod(8, load=-1.0, boundary=tb.Pinned(10.0), dtype=dtype, extra=[probe])
    probe.seen.clear()  # the states of the Model's one check of each term at construction
    q0 = torch.zeros(2, 1, 8, dtype=dtype)
    q0[0, 0, 4:] = math.pi - 1e-6
    res = tb.minimize(model, q0, method=method, gtol=1e-6 if dtype == F64 else 1e-3)
    assert probe.seen[0] > 1e12
    assert bool(res.converged), res
    assert res.energy.item() == pytest.approx(0.0, abs=1e-6)  # straight: the reference state
    assert_clean_outcome(res, model)


def test_float32_fold_that_overflows_is_a_clear_error():
    """A fold whose energy overflows float32 (2B/r = 1.6e9 times 2e30) is +inf,
    not NaN, and a solve from it says so."""
    model = rod(8, b=1e8, dtype=F32)
    q0 = torch.zeros(2, 1, 8, dtype=F32)
    q0[0, 0, 4:] = math.pi
    e = model.energy(q0)
    assert torch.isinf(e) and e > 0
    with pytest.raises(tb.NonFiniteError, match="not finite at the initial state") as info:
        tb.minimize(model, q0)
    assert torch.equal(info.value.result.q, q0) and not bool(info.value.result.converged)


def float32_bundle(c2=4.0, nx=0.3, n=3, dtype=F32):
    lat = tb.AxisymmetricLattice(3, 8, n, 1.4)
    terms = [tb.Bending(0.01, 0.1), tb.Springs(0.07), tb.NonOverlap(1e-3, c2), tb.AxialLoad(nx),
             tb.RadialPinchLoad(0.05)]
    return tb.Model(lat, terms, boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], dtype=dtype)


def test_float32_lbfgs_reaches_the_float64_minimum():
    """Near a float32 minimum the energy's rounding is larger than a step's
    decrease, so torch's strong-Wolfe line search fails on noise: the solve
    used to stop at gradient RMS 1.0e-4 ("the line search could make no
    progress") where SciPy reached 2.1e-6. The polish goes on, accepting on
    the slope within the energy's resolution, and converges (measured 1.3e-6,
    6e-8 from the float64 minimum's nodes)."""
    m64, m32 = float32_bundle(dtype=F64), float32_bundle()
    r64 = tb.minimize(m64, m64.initial_state(0), method="newton", gtol=1e-10)
    r32 = tb.minimize(m32, m64.initial_state(0).float(), method="lbfgs", gtol=3e-6)
    assert bool(r32.converged), r32.message
    assert_clean_outcome(r32, m32)
    assert (m64.positions(r64.q) - m32.positions(r32.q).double()).abs().max().item() < 1e-5


def test_float32_lbfgs_stops_at_its_floor_and_says_so():
    """Below the float32 floor (gtol 1e-9), the polish stops where no step
    betters the state, not converged, with the gradient it reached (measured
    8e-7, where torch's own L-BFGS stopped at 1.0e-4)."""
    m32 = float32_bundle()
    res = tb.minimize(m32, m32.initial_state(0), method="lbfgs", gtol=1e-9)
    assert not bool(res.converged) and res.message.startswith("stopped:"), res.message
    assert res.grad_rms.item() < 1e-5
    assert_clean_outcome(res, m32)


def test_float32_lbfgs_goes_on_past_a_trial_whose_gradient_overflows(monkeypatch):
    """Float32, NonOverlap c2 = 100 (exp(100) overflows), N_x = 3: the 12th
    evaluation is a trial with E = 6e31 and a finite gradient of 9e33, whose
    square (3e68) overflows. torch's line search turned it into a NaN step and
    every later trial was NaN: the solve stopped at E = -0.23 ("trial steps
    ... non-finite", 124 evaluations) where SciPy goes on to -8.7 in 60
    iterations. Such a trial is rejected now, like a non-finite one."""
    import torchbundle.solvers.lbfgs as lbfgs

    usable, verdicts = lbfgs._usable, []
    monkeypatch.setattr(lbfgs, "_usable", lambda g: verdicts.append(usable(g)) or verdicts[-1], raising=False)
    model = float32_bundle(c2=100.0, nx=3.0, n=4)
    res = tb.minimize(model, model.initial_state(1, amplitude=0.1), method="lbfgs", max_iter=60,
                      on_nonfinite="return")
    assert res.message == "reached max_iter=60 (gradient RMS above gtol)", res.message
    assert res.energy.item() < -5.0  # measured -8.3
    assert_clean_outcome(res, model)
    assert False in verdicts  # the overflowing trial happened


# ---------------------------------------------------------------------------
# Inverted tetrahedra: the penalty's linear continuation
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [F64, F32])
@pytest.mark.parametrize("c2", [1.0, 100.0, 800.0])
def test_penalty_gradient_never_nan(dtype, c2):
    """h(u) of docs/model.md §3 on extreme u. Where exp(C2) overflows (float32 C2 = 100,
    float64 C2 = 800) the energy of an inverted tetrahedron is +inf, but the
    gradient at every u ≥ -1 stays exact: before the double-where fix it was
    NaN there, at the reference state u = 1 too."""
    u = torch.tensor([-1e30, -1e6, -2.0, -1.0, 0.0, 1.0, 1e3, 1e30], dtype=dtype, requires_grad=True)
    c = torch.tensor(c2, dtype=dtype)
    h = penalty(u, c)
    (g,) = torch.autograd.grad(h.sum(), u)
    assert not torch.isnan(h).any() and not torch.isnan(g).any()
    assert (h >= 0).all()
    upper = u.detach() > -1
    expected = -c2 * torch.exp(-c2 * u.detach().double())
    assert torch.allclose(g[upper].double(), expected[upper], rtol=1e-5, atol=1e-40)  # float32 denormals
    if dtype == F64 and c2 <= 100:  # exp(C2) representable: finite everywhere
        assert torch.isfinite(h[1:]).all() and torch.isfinite(g[1:]).all()
        # linear below u = -1: slope -C2 exp(C2)
        assert g[1].item() == pytest.approx(-c2 * math.exp(c2), rel=1e-12)


@pytest.mark.parametrize("lattice", ["cartesian", "axisymmetric", "hexagonal"])
def test_collapsed_and_reversed_states_are_finite(lattice):
    """Extreme states of a full model: every filament reversed, every angle π, every edge along one direction (all nodes of a
    layer collapse onto a line), and random angles up to 10⁴ rad.
    Reversed (θ = π, φ = 0): every tetrahedron is inverted."""
    lat = {"cartesian": lambda: tb.CartesianLattice(2, 3, 4, 2.0),
           "axisymmetric": lambda: tb.AxisymmetricLattice(2, 4, 4, 2.0),
           "hexagonal": lambda: tb.HexagonalLattice(1, 4, 2.0)}[lattice]()
    load = tb.PinchLoad(0.1, 0.1) if lattice == "cartesian" else tb.RadialPinchLoad(0.1)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 10.0), tb.AxialLoad(0.5),
                           load, tb.RotationLoad(0.1)], boundary=[tb.Pinned(100.0, twist=0.5), tb.ClampedJoint()])
    shape = model.state_shape
    gen = torch.Generator().manual_seed(1)
    reversed_ = torch.zeros(shape, dtype=F64)
    reversed_[0] = math.pi  # t = -e_x: the mirror image of the reference state
    states = [reversed_, torch.full(shape, math.pi, dtype=F64),  # θ = φ = π is t = +e_x again
              torch.stack([torch.full(shape[1:], 0.7, dtype=F64), torch.full(shape[1:], math.pi / 2, dtype=F64)]),
              (torch.rand(shape, generator=gen, dtype=F64) * 2 - 1) * 1e4]
    for q in states:
        e, g = model.energy_and_grad(q)
        assert torch.isfinite(e) and torch.isfinite(g).all(), (q.flatten()[:3], e)
        for name, v in model.energies(q).items():
            assert torch.isfinite(v), name
    # reversed: every tetrahedron is inverted (u = -1: the mirror image)
    u = model.term("non_overlap").reduced_volumes(model.geometry(states[0]))
    assert torch.allclose(u, -torch.ones_like(u), atol=1e-9)


@pytest.mark.parametrize("lattice", ["cartesian", "axisymmetric", "hexagonal"])
def test_every_node_on_one_point_is_finite(lattice):
    """Every node of the bundle collapsed onto one point (a geometry no state
    reaches, as edges keep their length, given to the terms directly): every
    tetrahedron has u = 0, every spring d = 0 and every ρ = 0. Each term's
    energy and its gradient with respect to the nodes are finite."""
    lat = {"cartesian": lambda: tb.CartesianLattice(2, 3, 3, 1.0),
           "axisymmetric": lambda: tb.AxisymmetricLattice(2, 3, 3, 1.0),
           "hexagonal": lambda: tb.HexagonalLattice(1, 3, 1.0)}[lattice]()
    load = tb.PinchLoad(0.1, 0.2) if lattice == "cartesian" else tb.RadialPinchLoad(0.3)
    model = tb.Model(lat, [tb.Bending(1.0, 2.0), tb.Springs(0.5), tb.NonOverlap(0.1, 50.0), tb.AxialLoad(0.2), load,
                           tb.RotationLoad(0.1)], boundary=[tb.Pinned(3.0, twist=0.4), tb.Clamped(2.0)])
    q = model.reference_state()
    x = torch.zeros(lat.num_filaments, lat.n + 1, 3, dtype=F64, requires_grad=True)
    t = tb.tangents(q)
    geom = tb.Geometry(q=q, t=t, x=x, lattice=model.lattice)
    for term in model.terms:
        e = term.energy(geom)
        assert torch.isfinite(e), term.name
        if e.requires_grad:
            (g,) = torch.autograd.grad(e, x)
            assert torch.isfinite(g).all(), term.name
    u = model.term("non_overlap").reduced_volumes(geom)
    assert torch.equal(u, torch.zeros_like(u))
    # h(0) = 1 on every tetrahedron: C1 Σ ω s (the cut's weights, the per-length slice weight r)
    nov = model.term("non_overlap")
    expected = 0.1 * float(nov.tet_weights.sum()) * lat.cells.shape[0] * lat.n
    assert nov.energy(geom).item() == pytest.approx(expected)


# ---------------------------------------------------------------------------
# The spherical chart's poles φ = ±π/2
# ---------------------------------------------------------------------------

def test_energies_are_smooth_at_the_poles():
    """At φ = ±π/2 the azimuth θ is degenerate; tangents, nodes and every term
    are still smooth functions of (θ, φ): gradcheck in float64 passes there."""
    lat = tb.AxisymmetricLattice(1, 3, 3, 1.5)
    model = tb.Model(lat, [tb.Bending(0.5, 2.0), tb.Springs(0.3), tb.NonOverlap(0.05, 1.0), tb.AxialLoad(0.2),
                           tb.RadialPinchLoad(0.1), tb.RotationLoad(0.1)],
                     boundary=[tb.Pinned(3.0, twist=0.2), tb.ClampedJoint()])
    gen = torch.Generator().manual_seed(3)
    q = (torch.rand(model.state_shape, generator=gen, dtype=F64) * 2 - 1) * 0.5
    q[1, 0, 1] = math.pi / 2  # filament 0 points up on edge 1, filament 1 down
    q[1, 1, 1] = -math.pi / 2
    q[1, 2, :] = math.pi / 2  # filament 2 is vertical on every edge
    q.requires_grad_(True)
    assert torch.autograd.gradcheck(model.energy, (q,), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("phi0", [math.pi / 2, math.pi / 2 + 0.5])
def test_solve_through_the_pole(method, phi0):
    """A free filament started vertical (φ = π/2) or leaning back past vertical
    (φ = π/2 + 0.5, slightly bent), pulled by a tension above its reversed
    Euler load (π²/4) in the x-z plane (θ = 0): every edge turns through the
    pole to φ = 0, and the solve converges."""
    model = rod(8, load=-5.0, boundary=[])
    q0 = torch.zeros(2, 1, 8, dtype=F64)
    q0[1] = phi0 + 0.05 * torch.sin(torch.arange(8, dtype=F64))
    res = tb.minimize(model, q0, method=method, gtol=1e-7)
    assert bool(res.converged), res
    assert_clean_outcome(res, model)
    assert model.positions(res.q)[0, -1, 0].item() == pytest.approx(1.0, abs=1e-8)
    assert res.q[1].abs().max().item() < 1e-4  # every φ went from ≥ π/2 to 0


# ---------------------------------------------------------------------------
# The bundle axis, ρ = 0
# ---------------------------------------------------------------------------

def test_radial_distance_gradient_at_the_axis():
    x = torch.tensor([[0.3, 0.0, 0.0], [0.0, 1e-150, 0.0], [1.0, 0.6, 0.8]], dtype=F64, requires_grad=True)
    rho = radial_distance(x, torch.zeros(2, dtype=F64))
    (g,) = torch.autograd.grad(rho.sum(), x)
    assert torch.isfinite(g).all()
    assert rho[0].item() == 0.0 and torch.equal(g[0], torch.zeros(3, dtype=F64))
    assert torch.allclose(g[1], torch.tensor([0.0, 1.0, 0.0], dtype=F64))  # the tiny ρ keeps its unit gradient
    assert torch.allclose(g[2], torch.tensor([0.0, 0.6, 0.8], dtype=F64))


def test_boundary_filament_through_the_axis():
    """A triangulated lattice whose hull filament 0 sits at distance r from the
    axis: with θ = -π/2 its node 1 lies exactly on the axis (ρ = 0). The radial
    pinch's energy and gradient are finite there and continuous with nearby states."""
    pts = np.array([[1.0, 0.0], [-0.5, 0.8], [-0.5, -0.8]])  # centroid (0, 0)
    lat = tb.TriangulatedLattice(pts, 4, 4.0)  # r = 1
    model = tb.Model(lat, [tb.RadialPinchLoad(0.7), tb.Bending(0.1, 0.1), tb.Pinned(1.0)])
    q = torch.zeros(model.state_shape, dtype=F64)
    q[0, 0, 0] = -math.pi / 2
    x = model.positions(q)
    assert radial_distance(x[0, 1], lat.axis).item() == 0.0
    e, g = model.energy_and_grad(q)
    assert torch.isfinite(e) and torch.isfinite(g).all()
    for d in (1e-6, -1e-6):
        qd = q.clone()
        qd[0, 0, 0] += d
        assert model.energy(qd).item() == pytest.approx(e.item(), abs=1e-5)
    # the analysis measures that use ρ: finite value and gradient there too
    from torchbundle.analysis import measures

    for measure in (measures.mean_radius, measures.pinch_profile):
        qq = q.clone().requires_grad_(True)
        v = measure(tb.positions(tb.tangents(qq), lat.base, lat.r), lat).sum()
        (g,) = torch.autograd.grad(v, qq)
        assert torch.isfinite(v) and torch.isfinite(g).all(), measure.__name__


# ---------------------------------------------------------------------------
# A user's buggy term: the solver never loses work
# ---------------------------------------------------------------------------

class NaNBeyond(tb.EnergyTerm):
    """A user's buggy term: NaN once the end shortening passes ``limit``, else 0."""

    name = "buggy"

    def __init__(self, limit):
        super().__init__()
        self.limit = limit

    def energy(self, geom):
        short = geom.lattice.length - geom.x[..., :, -1, 0].sum(-1)
        # 0 * short, not zeros: a term needs a gradient path to q (Model checks it)
        return torch.where(short > self.limit, torch.full_like(short, math.nan), 0 * short)


class _NaNGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, short, limit):
        ctx.save_for_backward(short)
        ctx.limit = limit
        return torch.zeros_like(short)

    @staticmethod
    def backward(ctx, grad):
        (short,) = ctx.saved_tensors
        return torch.where(short > ctx.limit, torch.full_like(short, math.nan), torch.zeros_like(short)) * grad, None


class NaNGradBeyond(NaNBeyond):
    """A finite (zero) energy whose gradient is NaN beyond ``limit``."""

    name = "buggy_grad"

    def energy(self, geom):
        short = geom.lattice.length - geom.x[..., :, -1, 0].sum(-1)
        return _NaNGrad.apply(short, self.limit)


def buckling_with(term):
    """A rod at 1.5 P_Euler: its minimum shortens by 26%, beyond the buggy term's 5%."""
    return rod(8, 1.5 * P_EULER, extra=[term])


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("buggy", [NaNBeyond, NaNGradBeyond])
def test_nonfinite_region_keeps_best_state_and_says_so(method, buggy):
    model = buckling_with(buggy(0.05))
    q0 = model.initial_state(0)
    e0 = model.energy(q0).item()
    res = tb.minimize(model, q0, method=method, on_nonfinite="return", max_iter=2000)
    assert not bool(res.converged)
    assert "non-finite" in res.message, res.message
    assert_clean_outcome(res, model)
    assert res.energy.item() < e0
    assert res.evaluations < 2000  # the lbfgs closure used to spend its whole 3*max_iter budget (6026) here
    short = 1 - model.positions(res.q)[0, -1, 0].item()
    assert short <= 0.05
    with pytest.raises(tb.NonFiniteError, match="non-finite energy or gradient") as info:
        tb.minimize(model, q0, method=method, max_iter=2000)
    kept = info.value.result
    assert kept is not None and torch.isfinite(kept.q).all() and kept.energy.item() < e0
    assert all(math.isfinite(h) for h in flat(kept.history))


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
def test_nonfinite_start_raises_with_the_start_kept(method):
    model = buckling_with(NaNBeyond(-1.0))  # NaN everywhere
    q0 = model.initial_state(0)
    with pytest.raises(tb.NonFiniteError, match="initial state") as info:
        tb.minimize(model, q0, method=method)
    assert torch.equal(info.value.result.q.reshape(q0.shape), q0)
    res = tb.minimize(model, q0, method=method, on_nonfinite="return")
    assert not bool(res.converged) and torch.equal(res.q.reshape(q0.shape), q0)


def test_batched_nonfinite_scene_does_not_stop_the_others():
    """One scene of three runs into the buggy region: the other two converge."""
    limits = [1.0, 0.05, 1.0]

    class PerScene(tb.EnergyTerm):
        name = "buggy"

        def __init__(self):
            super().__init__()
            self.coefficient("limit", torch.tensor(limits, dtype=torch.float64), nonnegative=True)

        def energy(self, geom):
            short = geom.lattice.length - geom.x[..., :, -1, 0].sum(-1)
            return torch.where(short > self.limit, torch.full_like(short, math.nan), 0 * short)

    model = rod(8, 1.5 * P_EULER, extra=[PerScene()])
    q0 = model.initial_state([0, 1, 2])
    res = tb.minimize(model, q0, method="batched", on_nonfinite="return")
    assert res.converged.tolist() == [True, False, True]
    assert res.reasons[1].startswith("stopped: trial steps")
    assert torch.isfinite(res.q).all() and torch.isfinite(res.energy).all()


# ---------------------------------------------------------------------------
# Limits: max_iter and time_limit return the best state, not converged
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
def test_time_limit_returns_best_state(method):
    model = rod(64, 1.3 * P_EULER)
    q0 = model.initial_state(0)
    e0 = model.energy(q0).item()
    t = time.perf_counter()
    res = tb.minimize(model, q0, method=method, gtol=1e-300, time_limit=0.3)
    assert time.perf_counter() - t < 5.0
    assert not bool(res.converged)
    assert "time_limit" in res.message, res.message
    assert res.energy.item() < e0
    assert_clean_outcome(res, model, time_limit=0.3)
    assert res.energy.item() <= min(flat(res.history)) + 1e-12


def test_time_limit_bounds_a_whole_scipy_batch(monkeypatch):
    """SciPy solves a batch scene by scene; time_limit was each scene's, so
    S = 3 with 5 s ran 16 s (issue 16 item 12). It bounds the batch now, and
    each scene's reason names the caller's limit. The solvers read a fake
    clock that advances 0.01 s per reading, so the test counts clock readings,
    not the machine's speed or load (issue 23 item 12): with a limit per scene
    the three scenes would read 3 s and more."""
    readings = itertools.count()
    monkeypatch.setattr(time, "perf_counter", lambda: 0.01 * next(readings))
    loads = torch.tensor([1.2, 1.3, 1.4], dtype=F64) * P_EULER
    model = rod(64, loads)
    res = tb.minimize(model, model.initial_state([0, 1, 2]), method="scipy", gtol=1e-300, time_limit=1.0)
    elapsed = 0.01 * next(readings)
    monkeypatch.undo()
    assert 1.0 <= elapsed < 2.0, elapsed
    assert int(res.iterations[0]) > 10 and (res.iterations[1:] <= 1).all(), res.iterations
    assert not res.converged.any()
    assert res.reasons == ["reached time_limit=1.0s (for the whole batch)"] * 3, res.reasons
    assert_clean_outcome(res, model)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
def test_max_iter_returns_best_state_for_a_batch(method):
    loads = torch.tensor([1.2, 1.4], dtype=F64) * P_EULER
    model = rod(32, loads)
    q0 = model.initial_state([0, 1])
    e0 = model.energy(q0)
    res = tb.minimize(model, q0, method=method, gtol=1e-12, max_iter=4)
    assert not res.converged.any()
    assert (res.iterations <= 4).all()
    assert "max_iter" in res.message or "ITERATIONS" in res.message, res.message
    assert (res.energy < e0).all()
    assert_clean_outcome(res, model)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("batch", [False, True])
def test_ctrl_c_in_a_solve_carries_the_best_state(method, batch):
    """KeyboardInterrupt still stops the caller, and ``exc.result`` holds the
    best state so far, not converged, with its energy and history."""
    loads = torch.tensor([1.2, 1.4], dtype=F64) * P_EULER if batch else 1.3 * P_EULER
    model = rod(32, loads)
    q0 = model.initial_state([0, 1] if batch else 0)
    e0 = model.energy(q0)

    def ctrl_c(info):
        if info.iteration >= 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as info:
        tb.minimize(model, q0, method=method, gtol=1e-12, callback=ctrl_c)
    res = info.value.result
    assert res.q.shape == q0.shape
    assert not bool(torch.as_tensor(res.converged).any())
    assert "interrupted" in res.message, res.message
    # SciPy solves a batch scene by scene: the scenes after the interrupted one keep their start.
    assert (res.energy <= e0).all() and (res.energy.flatten()[0] < e0.flatten()[0])
    assert_clean_outcome(res, model)


# ---------------------------------------------------------------------------
# Determinism
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("dtype", [F64, F32])
def test_same_seed_same_bits(method, dtype):
    def solve():
        lat = tb.AxisymmetricLattice(2, 4, 6, 3.0)
        model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.8),
                               tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], dtype=dtype)
        return tb.minimize(model, model.initial_state(7), method=method, max_iter=60)

    a, b = solve(), solve()
    assert torch.equal(a.q, b.q) and torch.equal(a.energy, b.energy)
    assert a.history == b.history and int(a.iterations) == int(b.iterations)
    assert a.q.dtype == dtype


# ---------------------------------------------------------------------------
# Sweeps: an interrupt loses no finished run, and a rerun resumes
# ---------------------------------------------------------------------------

TINY = ["lattice.l=1", "lattice.m=3", "lattice.n=4", "lattice.length=2", "loads.np=0.0", "solver.gtol=1e-3",
        "solver.time_limit=null", "solver.max_iter=2000", "render=off"]
SWEEP_NX = (0.0, 0.005, 0.01, 0.015)


def make_cfg(*overrides):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def sweep(root, **kw):
    """A sequential sweep over the axial load, one folder per scene; returns the summaries."""
    from torchbundle.app import cli

    return [cli.run(make_cfg(*TINY, f"loads.nx={nx}", f"name=s{i}"), outdir=root / f"s{i}")
            for i, nx in enumerate(SWEEP_NX)]


def leftovers(root):
    """Temporary files of interrupted atomic writes."""
    return sorted(p.name for p in root.rglob("*") if ".tmp" in p.name)


def interrupt_scene(monkeypatch, name, after=1):
    """Make the solve of scene ``name`` raise KeyboardInterrupt (Ctrl-C) after ``after`` iterations."""
    from torchbundle.app import cli

    real = cli.minimize

    def minimize(model, q0, **kw):
        cb = kw.get("callback")

        def interrupting(info):
            if cb is not None:
                cb(info)
            if info.iteration >= after and current["name"] == name:
                raise KeyboardInterrupt

        kw["callback"] = interrupting
        return real(model, q0, **kw)

    current = {"name": None}
    real_solve_scene = cli.solve_scene

    def solve_scene(cfg, *a, **kw):
        current["name"] = cfg.name
        return real_solve_scene(cfg, *a, **kw)

    monkeypatch.setattr(cli, "minimize", minimize)
    monkeypatch.setattr(cli, "solve_scene", solve_scene)


def test_interrupted_sweep_keeps_finished_runs_and_resumes(tmp_path, monkeypatch):
    interrupt_scene(monkeypatch, "s2")
    with pytest.raises(KeyboardInterrupt):
        sweep(tmp_path)
    monkeypatch.undo()
    for i in (0, 1):
        assert (tmp_path / f"s{i}" / "summary.json").is_file()
        assert tb.load_result(tmp_path / f"s{i}" / "result.npz").q.shape == (2, 3, 4)
    assert not (tmp_path / "s2" / "summary.json").exists() and not (tmp_path / "s2" / "result.npz").exists()
    assert not (tmp_path / "s3").exists()
    assert leftovers(tmp_path) == []
    stamps = {i: (tmp_path / f"s{i}" / "result.npz").stat().st_mtime_ns for i in (0, 1)}
    again = sweep(tmp_path)
    assert [bool(s.get("skipped")) for s in again] == [True, True, False, False]
    for i in (0, 1):
        assert (tmp_path / f"s{i}" / "result.npz").stat().st_mtime_ns == stamps[i]
    assert all(s["converged"] for s in again)
    # A third pass finds everything done.
    assert all(s.get("skipped") for s in sweep(tmp_path))


def test_interrupt_while_writing_leaves_the_old_result_intact(tmp_path, monkeypatch):
    """Ctrl-C in the middle of rewriting result.npz: the previous file is
    untouched under its name, no temporary file is left, and the scene is
    marked incomplete, so a rerun redoes it."""
    from torchbundle.app import cli

    cfg = make_cfg(*TINY, "loads.nx=0.01")
    cli.run(cfg, outdir=tmp_path)
    before = (tmp_path / "result.npz").read_bytes()
    real_savez = np.savez

    def savez(f, **arrays):
        f.write(b"PK\x03\x04 half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez", savez)
    with pytest.raises(KeyboardInterrupt):
        cli.run(make_cfg(*TINY, "loads.nx=0.01", "resume=false"), outdir=tmp_path)
    monkeypatch.setattr(np, "savez", real_savez)
    assert (tmp_path / "result.npz").read_bytes() == before
    assert leftovers(tmp_path) == []
    assert not (tmp_path / "summary.json").exists()
    redo = cli.run(cfg, outdir=tmp_path)
    assert not redo.get("skipped") and redo["converged"]


@pytest.mark.parametrize("damage", ["truncated", "missing", "no_energy", "wrong_shape"])
def test_resume_redoes_a_scene_whose_result_is_damaged(tmp_path, damage, caplog):
    """summary.json says complete, but result.npz was truncated (a bad copy),
    deleted, or lacks a key / has a wrong shape (a KeyError from load_result
    once, which resume did not catch): resume does not trust it and redoes
    the scene."""
    import logging

    from torchbundle.app import cli

    cfg = make_cfg(*TINY, "loads.nx=0.01")
    first = cli.run(cfg, outdir=tmp_path)
    path = tmp_path / "result.npz"
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "missing":
        path.unlink()
    else:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if damage == "no_energy":
            del arrays["energy"]
        else:
            arrays["q"] = arrays["q"][..., :-1]
        with open(path, "wb") as f:
            np.savez(f, **arrays)
    with caplog.at_level(logging.WARNING, logger="torchbundle"):
        redo = cli.run(cfg, outdir=tmp_path)
    assert not redo.get("skipped")
    assert any("redoing the scene" in r.getMessage() for r in caplog.records)
    assert tb.load_result(path).energy == pytest.approx(first["energy"], rel=1e-12)


# ---------------------------------------------------------------------------
# Extreme parameters: converged, or a clear "did not converge", never a crash or a hang
# ---------------------------------------------------------------------------

def bundle(b_int=1.0, b_ext=10.0, k=0.01, c2=1.0, nx=0.5, n=6, dtype=F64):
    lat = tb.AxisymmetricLattice(2, 4, n, 3.0)
    return tb.Model(lat, [tb.Bending(b_int, b_ext), tb.Springs(k), tb.NonOverlap(1e-3, c2), tb.AxialLoad(nx),
                          tb.RadialPinchLoad(0.05)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], dtype=dtype)


@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
@pytest.mark.parametrize("factor", [10.0, 1e3])
def test_load_far_above_critical(method, factor):
    """A pinned rod at 10 and 1000 P_Euler: it folds straight back (x_end = -L),
    the only minimum the pinned end allows, E = N_x (x_end - L) = -2 N_x L."""
    model = rod(8, factor * P_EULER)
    res = tb.minimize(model, model.initial_state(0), method=method, gtol=1e-6, max_iter=3000, time_limit=20)
    assert bool(res.converged), res  # measured 17-53 iterations
    assert_clean_outcome(res, model, time_limit=20)
    assert res.energy.item() == pytest.approx(-2 * factor * P_EULER, rel=1e-9)


@pytest.mark.parametrize("case", [
    dict(b_int=1e-3, b_ext=10.0),  # B_ext/B_int = 1e4
    dict(k=1e-8), dict(k=1e2),
    dict(c2=100.0), dict(c2=100.0, nx=5.0),
    dict(c2=100.0, dtype=F32),  # exp(C2) overflows float32: inverted tetrahedra are +inf
    dict(nx=500.0),  # 10³ × a filament's Euler load here
], ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
@pytest.mark.parametrize("method", ["lbfgs", "scipy", "batched"])
def test_extreme_parameters_end_cleanly(case, method):
    model = bundle(**case)
    q0 = model.initial_state(0)
    try:
        res = tb.minimize(model, q0, method=method, gtol=1e-5 if model.dtype == F64 else 1e-2, max_iter=300,
                          time_limit=10, on_nonfinite="return")
    except tb.NonFiniteError as exc:  # pragma: no cover - the assertion says why
        pytest.fail(f"raised {exc}")
    assert_clean_outcome(res, model, time_limit=10)
    assert res.energy.item() <= model.energy(q0).item()


def test_four_hundred_edges_fast():
    """n = 400 at 1.1 P_Euler, 300 iterations: not converged, says so, finite."""
    model = rod(400, 1.1 * P_EULER)
    res = tb.minimize(model, model.initial_state(0), gtol=1e-7, max_iter=300, time_limit=20)
    assert_clean_outcome(res, model, time_limit=20)
    assert bool(res.converged) or "max_iter" in res.message or "time_limit" in res.message, res.message


@pytest.mark.slow
@pytest.mark.parametrize("method", ["scipy"])  # torch L-BFGS: not converged after its 300 s limit (measured)
def test_four_hundred_edges_buckle_like_the_elastica(method):  # scipy: 11 s, loaded machine
    from scipy.special import ellipe, ellipk
    import scipy.optimize

    model = rod(400, 1.1 * P_EULER)
    res = tb.minimize(model, model.initial_state(0), method=method, gtol=1e-7, max_iter=100000, time_limit=300)
    assert bool(res.converged), res
    m = scipy.optimize.brentq(lambda m: 4 * ellipk(m) ** 2 / math.pi ** 2 - 1.1, 1e-12, 0.999)
    exact = 2 * (1 - ellipe(m) / ellipk(m))
    assert 1 - model.positions(res.q)[0, -1, 0].item() == pytest.approx(exact, rel=0.01)


# ---------------------------------------------------------------------------
# Property-based: random lattices, coefficients and states
# ---------------------------------------------------------------------------

PROPERTY = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

lattices = st.one_of(
    st.builds(lambda l, m, n: tb.CartesianLattice(l, m, n, 1.5, width=1.0, height=0.7),
              st.integers(1, 3), st.integers(1, 3), st.integers(2, 4)),
    st.builds(lambda l, m, n: tb.AxisymmetricLattice(l, m, n, 1.5), st.integers(1, 2), st.integers(3, 5),
              st.integers(2, 4)),
)
stiffness = st.floats(0.0, 10.0, allow_nan=False)
load = st.floats(-2.0, 2.0, allow_nan=False)


def random_angles(shape, seed, amplitude):
    gen = torch.Generator().manual_seed(seed)
    return (torch.rand(shape, generator=gen, dtype=F64) * 2 - 1) * amplitude


@PROPERTY
@given(lat=lattices, b=st.tuples(stiffness, stiffness), k=st.tuples(stiffness, stiffness),
       c=st.tuples(stiffness, st.floats(0.0, 20.0)), c3=stiffness, twist=load, nx=load,
       seed=st.integers(0, 2 ** 31), amplitude=st.floats(0.0, 4.0))
def test_penalties_are_nonnegative_and_gradients_finite(lat, b, k, c, c3, twist, nx, seed, amplitude):
    terms = [tb.Bending(*b), tb.Springs(k[0], k_diag=k[1]), tb.NonOverlap(*c), tb.AxialLoad(nx),
             tb.RotationLoad(nx)]
    terms.append(tb.PinchLoad(nx, -nx) if lat.kind == "cartesian" else tb.RadialPinchLoad(nx))
    model = tb.Model(lat, terms, boundary=[tb.Pinned(c3, twist=twist), tb.Clamped(c3), tb.ClampedJoint()])
    q = random_angles(model.state_shape, seed, amplitude)
    energies = model.energies(q)
    for name in ("bending", "springs", "non_overlap", "pinned", "clamped", "clamped_joint"):
        assert energies[name].item() >= 0.0, (name, energies[name])
    e, g = model.energy_and_grad(q)
    if torch.isfinite(e):
        assert torch.isfinite(g).all()
    # the reference state is the minimum of every penalty
    e0 = model.energies(model.reference_state())
    for name in ("bending", "springs", "clamped", "clamped_joint"):
        assert e0[name].item() <= energies[name].item() + 1e-12
    assert e0["pinned"].item() == pytest.approx(c3 * ((lat.base[:, 1:] - lat.axis) ** 2).sum().item()
                                                * 2 * (1 - math.cos(twist)), abs=1e-9)


def rotate_state(q, beta):
    """The angles of every tangent turned through ``beta`` about +x, (..., 2, F, n).

    A rotation about x keeps t_x and turns (t_y, t_z); φ comes back from
    atan2(t_z, |(t_x, t_y)|), which is accurate near the poles (asin is not).
    """
    t = tb.tangents(q)
    c, s = math.cos(beta), math.sin(beta)
    tx, ty, tz = t[..., 0], t[..., 1] * c - t[..., 2] * s, t[..., 1] * s + t[..., 2] * c
    return torch.stack((torch.atan2(ty, tx), torch.atan2(tz, torch.hypot(tx, ty))), dim=-3)


def symmetric_terms(lat, coef):
    b, k, c1, c2, f, c3, twist = coef
    terms = [tb.Bending(b, 3 * b), tb.Springs(k, k_diag=2 * k), tb.NonOverlap(c1, c2), tb.AxialLoad(f),
             tb.RadialPinchLoad(f), tb.RotationLoad(-f)]
    return tb.Model(lat, terms, boundary=[tb.Pinned(c3, twist=twist), tb.ClampedJoint()])


coefficients = st.tuples(st.floats(0.01, 5.0), st.floats(0.0, 5.0), st.floats(0.0, 1.0), st.floats(0.0, 5.0), load,
                         st.floats(0.0, 5.0), load)


def assert_same_energies(a, b):
    for name in a:
        assert a[name].item() == pytest.approx(b[name].item(), rel=1e-9, abs=1e-10), name


@PROPERTY
@given(l=st.integers(1, 2), m=st.integers(3, 6), n=st.integers(2, 4), steps=st.integers(1, 5), coef=coefficients,
       seed=st.integers(0, 2 ** 31), amplitude=st.floats(0.0, 1.5))
def test_axisymmetric_energies_invariant_under_a_2pi_over_m_rotation(l, m, n, steps, coef, seed, amplitude):
    """Turning the whole bundle through 2π s/m about x maps the lattice to
    itself, filament (i, j) onto (i, j + s): every term but the thesis's
    angle clamp gives the same energy."""
    lat = tb.AxisymmetricLattice(l, m, n, 2.0)
    model = symmetric_terms(lat, coef)
    q = random_angles(model.state_shape, seed, amplitude)
    qr = rotate_state(q, 2 * math.pi * steps / m)
    i, j = torch.meshgrid(torch.arange(l), torch.arange(m), indexing="ij")
    target = (i * m + (j + steps) % m).flatten()
    q_rot = torch.empty_like(q)
    q_rot[:, target] = qr
    assert_same_energies(model.energies(q), model.energies(q_rot))


def test_half_step_rotation_is_not_a_symmetry():
    """The check above can fail: turning the state by π/m without a lattice
    symmetry changes the springs' and the non-overlap energy."""
    lat = tb.AxisymmetricLattice(2, 5, 3, 2.0)
    model = symmetric_terms(lat, (1.0, 2.0, 0.5, 1.0, 0.3, 1.0, 0.2))
    q = random_angles(model.state_shape, 0, 1.0)
    a, b = model.energies(q), model.energies(rotate_state(q, math.pi / 5))
    assert abs(a["springs"].item() - b["springs"].item()) > 1e-3 * a["springs"].item()
    assert abs(a["non_overlap"].item() - b["non_overlap"].item()) > 1e-3 * a["non_overlap"].item()


@PROPERTY
@given(seed=st.integers(0, 2 ** 31), count=st.integers(4, 9), beta=st.floats(-math.pi, math.pi), n=st.integers(2, 4),
       coef=coefficients, amplitude=st.floats(0.0, 1.5))
def test_triangulated_energies_invariant_under_any_rotation(seed, count, beta, n, coef, amplitude):
    """The same cross-section built from rotated points, with every tangent
    rotated too, has the same energies (the axis, the hull's tangential
    directions and the pinned targets all turn with it)."""
    from hypothesis import assume

    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=(count, 2))
    rot = np.array([[math.cos(beta), -math.sin(beta)], [math.sin(beta), math.cos(beta)]])
    try:
        lat = tb.TriangulatedLattice(pts, n, 2.0)
        lat_r = tb.TriangulatedLattice(pts @ rot.T, n, 2.0)
    except ValueError:
        assume(False)
    same = {frozenset(c) for c in lat.cells.tolist()} == {frozenset(c) for c in lat_r.cells.tolist()}
    assume(same and torch.equal(lat.boundary, lat_r.boundary))
    # Qhull may list a triangle from another first vertex (3 in 4 cases here),
    # and docs/model.md's prism cut P1-P3 starts at vertex a: other tetrahedra, so
    # another penalty for a deformed state. Give both the same vertex order.
    lat_r.cells = lat.cells.clone()
    try:
        a, b = symmetric_terms(lat, coef), symmetric_terms(lat_r, coef)
    except ValueError:  # a sliver triangle: degenerate reference tetrahedra
        assume(False)
    q = random_angles(a.state_shape, seed % 1000, amplitude)
    assert_same_energies(a.energies(q), b.energies(rotate_state(q, beta)))


@pytest.mark.slow
def test_ctrl_c_in_a_real_multirun_sweep(tmp_path):
    """SIGINT to ``python -m torchbundle -m ...`` while its second scene solves
    (each scene runs into a 3 s time limit): the finished scenes stay
    complete on disk, nothing partial is left, and rerunning the same
    command skips exactly those scenes and finishes the rest."""
    import os
    import signal
    import subprocess
    import sys

    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", HYDRA_FULL_ERROR="0")
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "torchbundle", "-m", "lattice.l=2", "lattice.m=6", "lattice.n=20", "render=off",
           "solver.gtol=1e-12", "solver.time_limit=3", "loads.nx=0.0,0.01,0.02", f"hydra.sweep.dir={sweep}"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 240
    while time.time() < deadline and not list(sweep.rglob("summary.json")):
        time.sleep(0.05)
    time.sleep(1.0)  # into the second scene's solve
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=120)
    assert p.returncode != 0, out[-2000:]
    done = sorted(s.parent for s in sweep.rglob("summary.json"))
    assert 1 <= len(done) < 3, out[-2000:]
    for d in done:
        assert tb.load_result(d / "result.npz").q.shape == (2, 12, 20)
    assert leftovers(sweep) == []
    again = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    log = again.stdout + again.stderr
    assert log.count("skipping") == len(done) and log.count("done:") == 3 - len(done), log[-3000:]
    assert len(list(sweep.rglob("summary.json"))) == 3


def test_same_config_same_bits_through_the_command_line(tmp_path):
    """Two runs of one config into two folders: q, the nodes and every energy
    in result.npz are bitwise identical."""
    from torchbundle.app import cli

    cfg = make_cfg(*TINY, "loads.nx=0.01", "seed=3")
    cli.run(cfg, outdir=tmp_path / "a")
    cli.run(cfg, outdir=tmp_path / "b")
    a, b = tb.load_result(tmp_path / "a" / "result.npz"), tb.load_result(tmp_path / "b" / "result.npz")
    assert np.array_equal(a.q, b.q) and np.array_equal(a.positions, b.positions)
    assert a.energies.keys() == b.energies.keys()
    assert all(np.array_equal(a.energies[k], b.energies[k]) for k in a.energies)
    assert int(a.iterations) == int(b.iterations) and a.evaluations == b.evaluations
