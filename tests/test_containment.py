"""Containment (docs/containment.md): a loop reference, hand calculations,
the tb.testing checks, bad input, and the thesis's breakthrough prevented."""
import math

import numpy as np
import pytest
import torch

import reference as ref
import torchbundle as tb
from torchbundle import testing as tbt


def sheath_radius_loop(poly, centre, point):
    """ρ_b along the direction of ``point``, written from docs/containment.md:
    find the bracketing vertices by comparing angles, then the cubic Hermite
    interpolant of the vertex radii in angle with Catmull-Rom slopes."""
    rel = poly - centre
    beta = np.arctan2(rel[:, 1], rel[:, 0])
    R = np.hypot(rel[:, 0], rel[:, 1])
    B = len(poly)
    gap = [(beta[(j + 1) % B] - beta[j]) % (2 * math.pi) for j in range(B)]
    alpha = math.atan2(point[1] - centre[1], point[0] - centre[0])
    for j in range(B):
        d = (alpha - beta[j]) % (2 * math.pi)
        if d < gap[j]:
            break
    else:
        raise AssertionError("no bracketing vertices")
    assert all(0 < g < math.pi for g in gap), "the test state folded the sheath"
    jn, jp, jnn = (j + 1) % B, (j - 1) % B, (j + 2) % B
    m_j = (R[jn] - R[jp]) / (gap[jp] + gap[j])
    m_n = (R[jnn] - R[j]) / (gap[j] + gap[jn])
    h, t = gap[j], d / gap[j]
    return ((2 * t**3 - 3 * t**2 + 1) * R[j] + (t**3 - 2 * t**2 + t) * h * m_j
            + (3 * t**2 - 2 * t**3) * R[jn] + (t**3 - t**2) * h * m_n)


def boundary_order(base, boundary):
    idx = np.nonzero(boundary)[0]
    rel = base[idx, 1:] - base[idx, 1:].mean(0)
    return idx[np.argsort(np.arctan2(rel[:, 1], rel[:, 0]))]


def loop_containment(x, base, boundary, c, margin=0.0):
    """E = c Σ_interior Σ_{k>=1} max(0, ρ - ρ_b + margin)², by explicit loops."""
    ring = boundary_order(base, boundary)
    E = 0.0
    for k in range(1, x.shape[1]):
        poly = x[ring, k, 1:]
        centre = poly.mean(0)
        for f in np.nonzero(~boundary)[0]:
            p = x[f, k, 1:]
            ex = np.linalg.norm(p - centre) - sheath_radius_loop(poly, centre, p) + margin
            E += c * max(0.0, ex) ** 2
    return E


def inside_polygon(poly, p):
    """Even-odd ray casting along +y: True if p is inside the polygon."""
    inside = False
    for j in range(len(poly)):
        a, b = poly[j], poly[(j + 1) % len(poly)]
        if (a[1] > p[1]) != (b[1] > p[1]):
            y_cross = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            if y_cross > p[0]:
                inside = not inside
    return inside


def nodes_outside(model, q):
    """Interior nodes (layers 1..n) outside their layer's boundary polygon,
    by ray casting, independent of the Containment code."""
    lat = model.lattice
    x = model.positions(q).detach().numpy()
    base, boundary = lat.base.numpy(), lat.boundary.numpy()
    ring = boundary_order(base, boundary)
    return sum(not inside_polygon(x[ring, k, 1:], x[f, k, 1:])
               for k in range(1, x.shape[1]) for f in np.nonzero(~boundary)[0])


LATTICES = {
    "axisymmetric": lambda: tb.AxisymmetricLattice(3, 6, 4, 2.0),
    "cartesian": lambda: tb.CartesianLattice(4, 3, 4, 2.0, width=1.0, height=1.2),
    "hexagonal": lambda: tb.HexagonalLattice(2, 3, 1.5, spacing=0.5),
    "jittered": lambda: tb.TriangulatedLattice(tb.lattice.hexagonal_points(2, 0.6)
                                              + np.random.default_rng(5).uniform(-0.06, 0.06, (19, 2)), 3, 1.5),
}


@pytest.mark.parametrize("kind", LATTICES)
def test_matches_loop_reference(kind):
    lat = LATTICES[kind]()
    margin = 0.01 if kind == "jittered" else 0.2  # jitter leaves some interior filaments near the hull
    model = tb.Model(lat, [tb.Containment(3.0, margin=margin)], scaling="thesis")  # the loop's per-node sum
    for seed in range(3):
        # Interior filaments swing widely, the sheath less, so that it stays
        # star-shaped about its centre (where the sheath radius is defined).
        q = tbt.random_state(model, seed, scale=0.8)
        q[:, lat.boundary] *= 0.25
        x = ref.nodes(q.numpy(), lat.base.numpy(), lat.n, lat.length)
        expected = loop_containment(x, lat.base.numpy(), lat.boundary.numpy(), 3.0, margin)
        assert expected > 0  # the random states do cross the sheath
        assert model.energy(q).item() == pytest.approx(expected, rel=1e-11)


def test_centre_filament_pushed_through_a_face():
    """Cartesian 3×3, width 1: the centre filament tilted rigidly by θ0 towards
    +y reaches y = 0.5 + k r sin θ0; the right face is at y = 1, so the
    excess along the ray is k r sin θ0 - 0.5 and E = c Σ_k max(0, ·)²."""
    n, L, th0, c = 6, 3.0, 0.5, 7.0
    lat = tb.CartesianLattice(3, 3, n, L, width=1.0, height=0.8)
    model = tb.Model(lat, [tb.Containment(c, margin=0.0)], scaling="thesis")
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0, 4] = th0
    r = L / n
    expected = c * sum(max(0.0, k * r * math.sin(th0) - 0.5) ** 2 for k in range(1, n + 1))
    assert expected > 0
    assert model.energy(q).item() == pytest.approx(expected, rel=1e-13)
    # per unit length: the trapezoid weights r, ..., r, r/2 on nodes 1..n
    per_length = tb.Model(lat, [tb.Containment(c, margin=0.0)])
    w = [r] * (n - 1) + [r / 2]
    expected = c * sum(w[k - 1] * max(0.0, k * r * math.sin(th0) - 0.5) ** 2 for k in range(1, n + 1))
    assert per_length.energy(q).item() == pytest.approx(expected, rel=1e-13)


def test_round_sheath_is_the_circle_through_its_filaments():
    """2 rings of m = 6: interior filament 0 at (0.5, 0) inclined by φ climbs
    to (0.5, k r sin φ). The straight sheath is a regular ring, where the
    Catmull-Rom slopes vanish and ρ_b = R at every angle: excess = ρ - R."""
    m, n, L, R, phi = 6, 4, 2.0, 1.0, 0.6
    lat = tb.AxisymmetricLattice(2, m, n, L, radius=R)
    model = tb.Model(lat, [tb.Containment(2.0, margin=0.0)], scaling="thesis")
    term = model.term("containment")
    assert term.interior[0].item() == 0
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[1, 0] = phi
    ex = term.excess(model.geometry(q))[0]
    r = L / n
    for k in range(1, n + 1):
        assert ex[k - 1].item() == pytest.approx(math.hypot(0.5, k * r * math.sin(phi)) - R, rel=1e-12, abs=1e-14)
    assert ex[-1].item() > 0 > ex[0].item()  # the top node is through the sheath, the first is not
    expected = 2.0 * sum(max(0.0, math.hypot(0.5, k * r * math.sin(phi)) - R) ** 2 for k in range(1, n + 1))
    assert model.energy(q).item() == pytest.approx(expected, rel=1e-12)


def test_straight_face_is_followed_closely():
    """Cartesian 5×9 (width 2, height 1): along the right face the sheath
    radius of a direction between two face filaments is within 1% of the
    straight face's, and exact at the filaments themselves."""
    lat = tb.CartesianLattice(5, 9, 2, 1.0, width=2.0, height=1.0)
    model = tb.Model(lat, [tb.Containment(1.0, margin=0.0)])
    term = model.term("containment")
    from torchbundle.energy.containment import sheath_radius

    yz = lat.base[:, 1:]
    a = yz[term.ring]
    c = a.mean(0)
    for z in (0.5, 0.55, 0.6, 0.625):  # right face y = 2; face filaments at z = 0.5, 0.75
        v = torch.tensor([[2.0, z]], dtype=torch.float64) - c
        rho_b, found = sheath_radius(v, a - c)
        assert bool(found.all())
        exact = float(torch.linalg.vector_norm(v))
        assert rho_b.item() == pytest.approx(exact, rel=1e-2 if z != 0.5 else 1e-13)


def test_tb_testing_checks():
    tbt.check_term(tb.Containment(50.0, margin=0.0))
    tbt.check_term(tb.Containment(50.0, margin=0.3))
    # and the random states used there reach the sheath (with the margin), so the checks bite
    for lat in tbt.small_lattices().values():
        model = tb.Model(lat, [tb.Containment(50.0, margin=0.3)])
        assert model.energy(tbt.random_state(model, 0)).item() > 0, lat.kind


def test_zero_inside_and_name():
    lat = tb.AxisymmetricLattice(3, 8, 5, 2.0)
    model = tb.Model(lat, [tb.Containment(10.0, margin=0.1)])
    q = tbt.random_state(model, 0, scale=0.02)
    assert model.energies(q)["containment"].item() == 0.0
    assert tb.Containment(0.0).is_zero() and not tb.Containment(1.0).is_zero()


def test_bad_input():
    with pytest.raises(ValueError, match=r"c must be >= 0"):
        tb.Containment(-1.0)
    with pytest.raises(TypeError, match="c must be a number or a tensor"):
        tb.Containment("stiff")
    with pytest.raises(ValueError, match="margin must be a finite number >= 0"):
        tb.Containment(1.0, margin=-0.1)
    with pytest.raises(ValueError, match="margin must be a finite number >= 0"):
        tb.Containment(1.0, margin=float("nan"))
    with pytest.raises(ValueError, match="Containment needs a boundary of at least 3 filaments"):
        tb.Model(tb.CartesianLattice(1, 2, 3, 1.0), [tb.Containment(1.0)])
    with pytest.raises(ValueError, match="some interior filament is not inside the sheath by more than "
                                         "margin=0.5"):
        tb.Model(tb.AxisymmetricLattice(3, 8, 3, 1.0), [tb.Containment(1.0, margin=0.5)])


# -- the thesis's breakthrough (thesis 6.1, 6.3.2) ------------------------------
def breakthrough_model(containment: bool):
    """Axisymmetric 3×8, n = 12, the literal reading of docs/model.md §7 (B_int 0.01,
    B_ext 0.1, K 1e-4, C3 10, L 2.6) under a radial pinch N_p = 0.2."""
    lat = tb.AxisymmetricLattice(3, 8, 12, 2.6)
    terms = [tb.Bending(0.01, 0.1), tb.Springs(1e-4), tb.NonOverlap(1e-3, 1.0, cut="thesis"), tb.RadialPinchLoad(0.2)]
    if containment:
        terms.append(tb.Containment(CONTAINMENT_C, margin=CONTAINMENT_MARGIN))
    return tb.Model(lat, terms, boundary=[tb.Clamped(10.0), tb.Pinned(10.0)], scaling="thesis")


CONTAINMENT_C, CONTAINMENT_MARGIN = 10.0, 0.05


def test_breakthrough_happens_without_and_not_with_containment():
    free = breakthrough_model(False)
    res_free = tb.minimize(free, free.initial_state(0), method="scipy", gtol=1e-5, max_iter=3000)
    assert bool(res_free.converged)
    out_free = nodes_outside(free, res_free.q)
    assert out_free >= 10, out_free  # measured: 32 of 192 interior nodes slip through the sheath

    held = breakthrough_model(True)
    res_held = tb.minimize(held, held.initial_state(0), method="scipy", gtol=1e-5, max_iter=3000)
    assert nodes_outside(held, res_held.q) == 0
    assert bool(res_held.converged)


def test_cartesian_breakthrough_through_the_faces():
    """Cartesian 4×4, n = 12, the same literal material, pinched on the faces
    (N_y = N_z = 0.05) and compressed (N_x = 0.3): measured 12 of 48 interior
    nodes through the faces without the term, none with it."""
    lat = tb.CartesianLattice(4, 4, 12, 2.6)

    def model(extra):
        return tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(1e-4), tb.NonOverlap(1e-3, 1.0, cut="thesis"),
                              tb.PinchLoad(0.05, 0.05), tb.AxialLoad(0.3)] + extra,
                        boundary=[tb.Clamped(10.0), tb.Pinned(10.0)], scaling="thesis")

    free, held = model([]), model([tb.Containment(10.0, margin=0.05)])
    res_free = tb.minimize(free, free.initial_state(0), method="scipy", gtol=1e-5, max_iter=3000)
    res_held = tb.minimize(held, held.initial_state(0), method="scipy", gtol=1e-5, max_iter=3000)
    assert bool(res_free.converged) and bool(res_held.converged)
    assert nodes_outside(free, res_free.q) >= 6
    assert nodes_outside(held, res_held.q) == 0
