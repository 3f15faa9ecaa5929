"""Every term on both lattices: gradcheck, a loop reference, reference-state checks."""
import math

import numpy as np
import pytest
import torch

import reference as ref
import torchbundle as tb


def random_state(model, seed=0, scale=0.3):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(model.state_shape, generator=g, dtype=torch.float64) * 2 - 1) * scale


def terms_for(lat):
    # the thesis's cut, compared with the loops of tests/reference.py (the achiral cut and the
    # per-length scaling: tests/test_physics.py)
    common = [tb.Bending(0.3, 2.0), tb.Springs(0.7, k_diag=0.4), tb.NonOverlap(0.05, 1.3, cut="thesis"), tb.AxialLoad(0.6),
              tb.RotationLoad(0.2), tb.Pinned(3.0, twist=0.3), tb.Clamped(2.0), tb.ClampedJoint()]
    if lat.kind == "cartesian":
        return common + [tb.PinchLoad(0.4, 0.25)]
    return common + [tb.RadialPinchLoad(0.35)]


def loop_energy(name, lat, q):
    qn = q.numpy()
    base, n, L = lat.base.numpy(), lat.n, lat.length
    x = ref.nodes(qn, base, n, L)
    x0 = ref.nodes(np.zeros_like(qn), base, n, L)
    stiff, ij = lat.stiff.numpy(), lat.ij.numpy()
    l, m = getattr(lat, "l", 1), getattr(lat, "m", 1)
    axis = lat.axis.numpy()
    return {
        "bending": lambda: ref.bending(qn, stiff, n, L, 0.3, 2.0),
        "springs": lambda: ref.springs(x, x0, lat.pairs.tolist(), n, 0.7, 0.4),
        "non_overlap": lambda: ref.non_overlap(x, x0, lat.cells.tolist(), n, 0.05, 1.3),
        "axial": lambda: ref.axial(x, 0.6) - 0.6 * lat.num_filaments * L,  # relative to the reference end
        "pinch": lambda: ref.pinch(x, base, ij, l, m, 0.4, 0.25),
        "radial_pinch": lambda: ref.radial_pinch(x, base, lat.boundary.numpy(), axis, 0.35),
        "rotation": lambda: (ref.rotation_cartesian if lat.kind == "cartesian" else ref.rotation_axisymmetric)(
            x, base, ij, l, m, 0.2),
        "pinned": lambda: ref.pinned(x, base, axis, 3.0, 0.3),
        "clamped": lambda: ref.clamped(qn, 2.0),
        "clamped_joint": lambda: ref.clamped_joint(qn, stiff, n, L, 0.3, 2.0),
    }[name]()


def test_every_term_matches_loop_reference(small_lattice):
    model = tb.Model(small_lattice, terms_for(small_lattice), scaling="thesis")
    for seed in range(3):
        q = random_state(model, seed)
        got = model.energies(q)
        for name, value in got.items():
            assert value.item() == pytest.approx(loop_energy(name, small_lattice, q), rel=1e-11, abs=1e-12), name


def test_triangulated_non_overlap_matches_loop():
    rng = np.random.default_rng(3)
    lat = tb.TriangulatedLattice(rng.uniform(-1, 1, (9, 2)), 3, 1.5)
    model = tb.Model(lat, [tb.NonOverlap(0.05, 1.3, cut="thesis"), tb.RadialPinchLoad(0.35), tb.Springs(0.7, 0.4)],
                     scaling="thesis")
    q = random_state(model, 1)
    e = model.energies(q)
    assert e["non_overlap"].item() == pytest.approx(loop_energy("non_overlap", lat, q), rel=1e-11)
    assert e["springs"].item() == pytest.approx(loop_energy("springs", lat, q), rel=1e-11)
    assert e["radial_pinch"].item() == pytest.approx(loop_energy("radial_pinch", lat, q), rel=1e-11)


@pytest.mark.parametrize("index", range(9))
def test_gradcheck_each_term(small_lattice, index):
    terms = terms_for(small_lattice)
    term = terms[index]
    extra = [tb.Bending(0.3, 2.0)] if isinstance(term, tb.ClampedJoint) else []
    model = tb.Model(small_lattice, extra + [term])
    q = random_state(model, 7).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda qq: model.energies(qq)[term.name], (q,), eps=1e-6, atol=1e-7, rtol=1e-6)


def test_reference_state_is_stationary(small_lattice):
    """Bending, springs and boundary energies vanish with their gradients at q = 0."""
    terms = [tb.Bending(0.3, 2.0), tb.Springs(0.7), tb.Pinned(3.0), tb.Clamped(2.0), tb.ClampedJoint()]
    model = tb.Model(small_lattice, terms)
    q = torch.zeros(model.state_shape, dtype=torch.float64, requires_grad=True)
    for name, e in model.energies(q).items():
        (g,) = torch.autograd.grad(e, q, retain_graph=True)
        assert e.item() == 0.0, name
        assert g.abs().max().item() < 1e-14, name


def test_bending_of_a_circular_arc():
    """Constant turning angle δ between edges: E = (n-1)(2B/r) tan²(δ/2)."""
    n, L, B, delta = 10, 2.0, 0.7, 0.2
    lat = tb.CartesianLattice(1, 1, n, L)
    model = tb.Model(lat, [tb.Bending(B, B)])
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0, 0] = delta * torch.arange(n, dtype=torch.float64)
    assert model.energy(q).item() == pytest.approx((n - 1) * 2 * B / lat.r * math.tan(delta / 2) ** 2, rel=1e-13)


def test_springs_of_a_tilted_filament():
    """Two filaments W apart along y; filament b tilted rigidly by θ0 in the x-y plane."""
    n, L, W, K, Kd, th0 = 6, 3.0, 0.5, 0.8, 0.3, 0.1
    lat = tb.CartesianLattice(1, 2, n, L, width=W)
    model = tb.Model(lat, [tb.Springs(K, k_diag=Kd)], scaling="thesis")
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0, 1] = th0
    r = L / n
    k = np.arange(n + 1)
    xb = np.stack([k * r * math.cos(th0), W + k * r * math.sin(th0)], 1)
    xa = np.stack([k * r, 0 * k], 1)
    g = lambda d, d0, c: 0.5 * c * ((d - d0) / d0) ** 2  # noqa: E731
    E = sum(g(np.linalg.norm(xb[i] - xa[i]), W, K) for i in range(n + 1))
    dd = math.hypot(r, W)
    E += sum(g(np.linalg.norm(xb[i + 1] - xa[i]), dd, Kd) for i in range(n))
    E += sum(g(np.linalg.norm(xb[i - 1] - xa[i]), dd, Kd) for i in range(1, n + 1))
    assert model.energy(q).item() == pytest.approx(E, rel=1e-12)


def test_unsigned_non_overlap_matches_thesis():
    lat = tb.CartesianLattice(2, 2, 3, 1.0)
    model = tb.Model(lat, [tb.NonOverlap(0.1, 2.0, signed=False, cut="thesis")], scaling="thesis")
    q = random_state(model, 2, scale=1.0)
    x = ref.nodes(q.numpy(), lat.base.numpy(), 3, 1.0)
    x0 = ref.nodes(np.zeros_like(q.numpy()), lat.base.numpy(), 3, 1.0)
    assert model.energy(q).item() == pytest.approx(ref.non_overlap(x, x0, lat.cells.tolist(), 3, 0.1, 2.0, False))


def test_axial_load_is_end_shortening_work():
    lat = tb.CartesianLattice(1, 1, 4, 2.0)
    model = tb.Model(lat, [tb.AxialLoad(1.5)])
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    assert model.energy(q).item() == 0.0  # relative to the reference end x = L
    q[0, 0, :] = math.pi / 2  # the end node comes back to x = 0: shortening L
    assert model.energy(q).item() == pytest.approx(-1.5 * 2.0, abs=1e-14)
