"""Mesh-independent physics (docs/model-physics.md): per-length energies converge in n, the thesis's
per-node form is one named option with a tested conversion, the non-overlap cut is achiral, and every
load's energy is zero at the reference state."""
import math

import numpy as np
import pytest
import torch

import reference as ref
import torchbundle as tb
from torchbundle.energy.springs import thesis_equivalent

L = 1.4


# -- a smooth deformation field, sampled at any n -----------------------------------------------
def smooth_state(lat, amplitude=0.15):
    """θ_f(s), φ_f(s) smooth in the arc length s (different on each filament), sampled at the edge
    midpoints s_k = (k - 1/2) r: the same continuous field at every n. Zero angle at the base and
    zero slope (curvature) at both ends, as a clamped base and a free far end have: the bending
    sum over the interior joints then misses no end contribution (it is O(1/n) otherwise)."""
    n, F = lat.n, lat.num_filaments
    s = (torch.arange(n, dtype=torch.float64) + 0.5) * (lat.length / n)
    f = torch.arange(F, dtype=torch.float64)[:, None]
    u = s[None, :] / lat.length
    c1, c2 = 1 - torch.cos(math.pi * u), 1 - torch.cos(2 * math.pi * u)
    theta = amplitude * (c1 * torch.cos(0.7 * f) + 0.3 * c2 * torch.sin(1.3 * f + 0.2))
    phi = amplitude * (0.8 * c2 * torch.cos(0.4 * f) + 0.2 * c1 * torch.sin(0.9 * f + 1.0))
    return torch.stack((theta, phi))


def all_terms(kind):
    terms = [tb.Bending(0.3, 2.0), tb.Springs(0.7, k_diag=0.4), tb.NonOverlap(0.05, 1.3), tb.AxialLoad(0.6),
             tb.RotationLoad(0.2)]
    terms.append(tb.PinchLoad(0.4, 0.25) if kind == "cartesian" else tb.RadialPinchLoad(0.35))
    if kind == "axisymmetric":
        terms.append(tb.Containment(3.0, margin=0.0))
    return terms, [tb.Pinned(3.0, twist=0.3), tb.ClampedJoint(end="base"), tb.Clamped(2.0, end="far")]


def lattice_of(kind, n):
    if kind == "cartesian":
        return tb.CartesianLattice(3, 3, n, L)
    if kind == "axisymmetric":
        return tb.AxisymmetricLattice(2, 6, n, L)
    return tb.HexagonalLattice(1, n, L, spacing=0.5)


# Every term converges at second order on this field (measured orders 1.92-2.02, n = 12..96);
# the base's joint clamp (B/r) θ(r/2)² = O(r³) vanishes (order 2.99). The containment penalty is exactly zero (the field keeps interior nodes inside).
@pytest.mark.parametrize("kind", ["cartesian", "axisymmetric", "triangulated"])
def test_every_term_converges_as_n_grows_at_fixed_per_length_coefficients(kind):
    E = {}
    for n in (12, 24, 48, 96) if kind != "triangulated" else (12, 24, 48):
        lat = lattice_of(kind, n)
        terms, bcs = all_terms(kind)
        model = tb.Model(lat, terms, boundary=bcs)
        for name, v in model.energies(smooth_state(lat)).items():
            E.setdefault(name, []).append(float(v))
    for name, e in E.items():
        d = np.abs(np.diff(e))  # |E(24)-E(12)|, |E(48)-E(24)|, |E(96)-E(48)|
        if name == "containment":
            assert max(e) == 0.0
            continue
        if name == "clamped_joint":
            assert np.all(np.array(e[1:]) < 0.15 * np.array(e[:-1])), (name, e)  # -> 0 at O(r³): ratios 1/8
            continue
        if d.max() < 1e-10 * np.abs(e).max():
            # the end positions (axial, pinned): the midpoint rule is spectrally accurate for a
            # field whose odd derivatives vanish at both ends (Euler-Maclaurin)
            assert name in ("axial", "pinned"), (name, e)
            continue
        order = np.log2(d[:-1] / d[1:])
        assert np.all(order > 1.8), (name, e, order)  # second order


def test_thesis_form_does_not_converge():
    """At fixed per-node coefficients the thesis's springs and non-overlap energies grow with n."""
    E = []
    for n in (12, 24, 48):
        lat = tb.AxisymmetricLattice(2, 6, n, L)
        model = tb.Model(lat, [tb.Springs(0.7, 0.4), tb.NonOverlap(0.05, 1.3, cut="thesis")], scaling="thesis")
        E.append({k: float(v) for k, v in model.energies(smooth_state(lat)).items()})
    for name in ("springs", "non_overlap"):
        assert E[2][name] > 1.8 * E[1][name] > 3.2 * E[0][name], name


# -- the thesis option and the conversion -------------------------------------------------------
def loop_energies(lat, q, scaling, cut):
    """tests/reference.py's loops with node weights (per_length: trapezoid r..r, r/2; thesis: 1)."""
    qn = q.numpy()
    n, r = lat.n, lat.r
    base = lat.base.numpy()
    x = ref.nodes(qn, base, n, lat.length)
    x0 = ref.nodes(np.zeros_like(qn), base, n, lat.length)
    w = np.full(n, r) if scaling == "per_length" else np.ones(n)
    if scaling == "per_length":
        w[-1] = r / 2
    s = r if scaling == "per_length" else 1.0
    out = {
        "non_overlap": s * ref.non_overlap(x, x0, lat.cells.tolist(), n, 0.05, 1.3, cut=cut),
        "axial": ref.axial(x, 0.6) - 0.6 * lat.num_filaments * lat.length,
        "radial_pinch": ref.radial_pinch(x, base, lat.boundary.numpy(), lat.axis.numpy(), 0.35, w),
        "rotation": ref.rotation_axisymmetric(x, base, lat.ij.numpy(), lat.l, lat.m, 0.2, w),
        "springs": (ref.springs(x, x0, lat.pairs.tolist(), n, 0.7, 0.4) if scaling == "thesis"
                    else ref.link_springs(qn, x, base, lat.pairs.tolist(), n, r, 0.7, 0.4)),
    }
    return out


@pytest.mark.parametrize("scaling", ["per_length", "thesis"])
@pytest.mark.parametrize("cut", ["achiral", "thesis"])
def test_terms_match_loop_references(scaling, cut):
    lat = tb.AxisymmetricLattice(2, 5, 4, L)
    model = tb.Model(lat, [tb.Springs(0.7, 0.4), tb.NonOverlap(0.05, 1.3, cut=cut), tb.AxialLoad(0.6),
                           tb.RadialPinchLoad(0.35), tb.RotationLoad(0.2)], scaling=scaling)
    for seed in range(2):
        q = model.initial_state(seed, 0.4)
        got, want = model.energies(q), loop_energies(lat, q, scaling, cut)
        for name, v in want.items():
            assert float(got[name]) == pytest.approx(v, rel=1e-11, abs=1e-13), name


@pytest.mark.parametrize("scaling", ["per_length", "thesis"])
@pytest.mark.parametrize("lattice", ["hexagonal", "triangulated"])
def test_achiral_cut_of_a_prism_matches_its_six_staircase_cuts(scaling, lattice):
    """On prisms (triangular cells) the achiral cut is the mean of the six staircase cuts, one per
    vertex order (docs/model.md, "Achiral non-overlap cut"): tests/reference.py sums all 18 tetrahedra at weight 1/6, the
    library its 12 distinct ones at 1/3 and 1/6. The lattices above are all quads, so twelve equal
    weights of 1/4 (the same sum, the same reference energy) passed before (issue 23 item 21)."""
    if lattice == "hexagonal":
        lat = tb.HexagonalLattice(1, 4, L)
    else:
        rng = np.random.default_rng(3)
        pts = np.c_[np.cos(np.arange(6) * math.pi / 3), np.sin(np.arange(6) * math.pi / 3)]
        lat = tb.TriangulatedLattice(np.concatenate([[[0.1, -0.05]], pts + 0.05 * rng.standard_normal((6, 2))]),
                                     4, L)
    assert lat.cells.shape[1] == 3
    model = tb.Model(lat, [tb.NonOverlap(0.05, 1.3, cut="achiral")], scaling=scaling)
    base = lat.base.numpy()
    x0 = ref.nodes(np.zeros(model.state_shape), base, lat.n, lat.length)
    s = lat.r if scaling == "per_length" else 1.0
    for seed in range(2):
        q = model.initial_state(seed, 0.4)
        x = ref.nodes(q.numpy(), base, lat.n, lat.length)
        want = s * ref.non_overlap(x, x0, lat.cells.tolist(), lat.n, 0.05, 1.3, cut="achiral")
        assert float(model.energy(q)) == pytest.approx(want, rel=1e-11)
        # and the cut is not the thesis's one here: the comparison can tell cuts apart
        assert want != pytest.approx(s * ref.non_overlap(x, x0, lat.cells.tolist(), lat.n, 0.05, 1.3), rel=1e-6)


def test_conversion_to_the_thesis_form():
    """At a given n: C1_len = C1_node n/L gives the thesis's non-overlap energy exactly; a distributed
    load N_len = N_node n/L gives it up to the far-end node, which the per-length form weights by 1/2."""
    n = 12
    lat = tb.AxisymmetricLattice(2, 6, n, L)
    node = dict(c1=0.05, np=0.35, nrot=0.2)
    length = {k: v * n / L for k, v in node.items()}

    def model(c, scaling):
        return tb.Model(lat, [tb.NonOverlap(c["c1"], 1.3), tb.RadialPinchLoad(c["np"]), tb.RotationLoad(c["nrot"])],
                        scaling=scaling)

    thesis, per_length = model(node, "thesis"), model(length, "per_length")
    for seed in range(3):
        q = thesis.initial_state(seed, 0.3)
        a, b = thesis.energies(q), per_length.energies(q)
        assert float(a["non_overlap"]) == pytest.approx(float(b["non_overlap"]), rel=1e-13)
        x = thesis.positions(q)
        rho = torch.linalg.vector_norm(x[lat.boundary, -1, 1:], dim=-1)
        end_pinch = 0.35 * float((rho - torch.linalg.vector_norm(lat.base[lat.boundary, 1:], dim=-1)).sum())
        assert float(a["radial_pinch"]) == pytest.approx(float(b["radial_pinch"]) + end_pinch / 2, rel=1e-12)
        end_rot = -0.2 * float(((x[:, -1] - lat.base) * lat.tangent).sum())
        assert float(a["rotation"]) == pytest.approx(float(b["rotation"]) + end_rot / 2, rel=1e-12)


def test_coupling_conversion_matches_the_thesis_springs_at_small_strain():
    """thesis_equivalent's (k, k_diag) give the thesis springs' energy for a small smooth field on a
    pair (the forms differ at O(r) near the ends: nodes versus midpoints)."""
    n, d0 = 48, 0.3
    lat = tb.CartesianLattice(1, 2, n, L, width=d0)
    K, Kd = 0.7, 0.4
    kl, kdl = thesis_equivalent(K, Kd, d0, lat.r)
    thesis = tb.Model(lat, [tb.Springs(K, Kd)], scaling="thesis")
    per_length = tb.Model(lat, [tb.Springs(kl, kdl)])
    s = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    for field in ("stretch", "slide"):
        q = torch.zeros(2, 2, n, dtype=torch.float64)
        if field == "stretch":  # the filaments part in y: the links stretch
            q[0, 0], q[0, 1] = -0.01 * torch.sin(math.pi * s), 0.01 * torch.sin(math.pi * s)
        else:  # both bend the same way in z: the pair shears (its links slide)
            q[1, 0] = q[1, 1] = 0.02 * torch.sin(math.pi * s)
            q[0, 1] = 0.01 * torch.sin(math.pi * s)  # and stretches a little (the slide alone is O(r²))
        a, b = float(thesis.energy(q)), float(per_length.energy(q))
        assert a == pytest.approx(b, rel=0.05), field


def test_scaling_is_named():
    lat = tb.CartesianLattice(1, 2, 3, 1.0)
    with pytest.raises(ValueError, match=r"scaling must be one of \('per_length', 'thesis'\), got 'node'"):
        tb.Model(lat, [tb.Springs(1e-4)], scaling="node")
    with pytest.raises(ValueError, match=r"cut must be one of \('achiral', 'thesis'\), got 'left'"):
        tb.NonOverlap(1e-3, cut="left")
    with pytest.raises(ValueError, match="link_strains is the per_length coupling"):
        m = tb.Model(lat, [tb.Springs(1e-4)], scaling="thesis")
        m.term("springs").link_strains(m.geometry(m.reference_state()))
    with pytest.raises(ValueError, match="d0 and r must be > 0"):
        thesis_equivalent(1.0, 1.0, 0.0, 0.1)


# -- energies relative to the reference state ---------------------------------------------------
@pytest.mark.parametrize("kind", ["cartesian", "axisymmetric", "triangulated"])
@pytest.mark.parametrize("scaling", ["per_length", "thesis"])
def test_every_load_is_zero_at_the_reference_state(kind, scaling):
    lat = lattice_of(kind, 5)
    terms, bcs = all_terms(kind)
    bcs[0] = tb.Pinned(3.0)  # a twist is a prescribed end displacement: not zero at q = 0
    model = tb.Model(lat, terms, boundary=bcs, scaling=scaling)
    e = model.energies(model.reference_state())
    for name in ("axial", "pinch", "radial_pinch", "rotation"):  # loads: exactly zero
        if name in e:
            assert float(e[name]) == 0.0, name
    for name in ("bending", "springs", "pinned", "clamped", "clamped_joint", "containment"):
        if name not in e:
            continue
        # the thesis's springs carry the rounding of |x_b - x_a| (6e-32); per_length is exact
        assert abs(float(e[name])) <= (1e-28 if scaling == "thesis" else 0.0), name
    # the non-overlap penalty keeps its constant C1 Σ ω exp(-C2) (one per tetrahedron's weight)
    T = lat.cells.shape[0] * lat.n * (4 if lat.cell_size == 4 else 3)
    s = lat.r if scaling == "per_length" else 1.0
    assert float(e["non_overlap"]) == pytest.approx(0.05 * s * T * math.exp(-1.3), rel=1e-12)


def test_axial_energy_is_minus_force_times_end_shortening():
    lat = tb.CartesianLattice(1, 1, 4, 2.0)
    model = tb.Model(lat, [tb.AxialLoad(1.5)])
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0, 0, :2] = 0.5  # two edges of four turn by 0.5
    shortening = 2.0 / 4 * 2 * (1 - math.cos(0.5))
    assert model.energy(q).item() == pytest.approx(-1.5 * shortening, rel=1e-13)


# -- mirror and rotation symmetry --------------------------------------------------------------
def map_state(q, perm, mirror=None, beta=None):
    """The state of the mirrored (``"y"``: y -> -y about the axis, ``"z"``) or turned (β about +x)
    bundle: tangents (t_x, t_y, t_z) map to (t_x, -t_y, t_z) (θ -> -θ), (t_x, t_y, -t_z) (φ -> -φ)
    or the turned vector (geometry.py's θ = atan2(t_y, t_x), φ = asin t_z), and filament f's
    angles move to filament perm[f]."""
    if mirror == "y":
        qm = torch.stack((-q[0], q[1]))
    elif mirror == "z":
        qm = torch.stack((q[0], -q[1]))
    else:
        t = tb.tangents(q)
        c, s = math.cos(beta), math.sin(beta)
        tx, ty, tz = t[..., 0], c * t[..., 1] - s * t[..., 2], s * t[..., 1] + c * t[..., 2]
        qm = torch.stack((torch.atan2(ty, tx), torch.atan2(tz, torch.hypot(tx, ty))))
    out = torch.empty_like(q)
    out[:, perm] = qm
    return out


def symmetric_scene(lat, nrot=0.2, twist=0.3, clamp=True, cut="achiral", scaling="per_length", pinch=(0.4, 0.25)):
    """Every built-in term. A mirror reverses the sense of the rotation load and of a twist: the
    mirrored model has -nrot and -twist."""
    terms = [tb.Bending(0.3, 2.0), tb.Springs(0.7, k_diag=0.4), tb.NonOverlap(0.05, 1.3, cut=cut),
             tb.AxialLoad(0.6), tb.RotationLoad(nrot)]
    if lat.kind == "cartesian":
        terms.append(tb.PinchLoad(*pinch))
    else:
        terms += [tb.RadialPinchLoad(0.35), tb.Containment(3.0, margin=0.0)]
    bcs = [tb.Pinned(3.0, twist=twist), tb.ClampedJoint(end="base")] + ([tb.Clamped(2.0, end="far")] if clamp else [])
    return tb.Model(lat, terms, boundary=bcs, scaling=scaling)


def symmetries():
    """(lattice, perm, mirror, beta, mirrored?) for each lattice symmetry tested."""
    out = []
    l, m = 3, 4
    cart = tb.CartesianLattice(l, m, 4, L, width=1.5, height=1.0)
    i, j = cart.ij[:, 0], cart.ij[:, 1]
    out.append(("cartesian y", cart, i * m + (m - 1 - j), "y", None))
    out.append(("cartesian z", cart, (l - 1 - i) * m + j, "z", None))
    sq = tb.CartesianLattice(3, 3, 4, L)
    i, j = sq.ij[:, 0], sq.ij[:, 1]
    # turning by +90° about +x maps (y, z) -> (-z, y) about the centre: (i, j) -> (j, 2 - i)
    out.append(("cartesian 90", sq, j * 3 + (2 - i), None, math.pi / 2))
    ax = tb.AxisymmetricLattice(2, 6, 4, L)
    i, j = ax.ij[:, 0], ax.ij[:, 1]
    out.append(("axisymmetric z", ax, i * 6 + (-j) % 6, "z", None))
    out.append(("axisymmetric y", ax, i * 6 + (3 - j) % 6, "y", None))
    out.append(("axisymmetric 60", ax, i * 6 + (j + 1) % 6, None, math.pi / 3))
    hexa = tb.HexagonalLattice(1, 4, L)
    out.append(("hexagonal", hexa, None, "z", None))
    return out


@pytest.mark.parametrize("case", range(7))
def test_every_term_is_invariant_under_the_lattice_symmetries(case):
    name, lat, perm, mirror, beta = symmetries()[case]
    if perm is None:  # find it from the points: the mirror image of filament f's base
        yz = lat.base[:, 1:] - lat.axis
        image = yz * torch.tensor([1.0, -1.0] if mirror == "z" else [-1.0, 1.0], dtype=torch.float64)
        perm = torch.cdist(image, yz).argmin(1)
        assert torch.allclose(yz[perm], image, atol=1e-12)
    flip = -1.0 if mirror else 1.0
    # the thesis's angle clamp θ² + φ² is not invariant under a turn (θ, φ mix non-linearly)
    model = symmetric_scene(lat, clamp=mirror is not None)
    # a quarter turn takes the y faces to the z faces: N_y and N_z swap
    image = symmetric_scene(lat, nrot=0.2 * flip, twist=0.3 * flip, clamp=mirror is not None,
                            pinch=(0.4, 0.25) if mirror else (0.25, 0.4))
    for seed in range(3):
        q = model.initial_state(seed, 0.5)
        a, b = model.energies(q), image.energies(map_state(q, perm, mirror, beta))
        assert set(a) == set(b)
        for term in a:
            assert float(b[term]) == pytest.approx(float(a[term]), rel=1e-12, abs=1e-14), (name, term)


def test_the_thesis_cut_is_chiral():
    """The check above fails for the thesis's cut: a mirror changes its non-overlap energy."""
    _, lat, perm, mirror, _ = symmetries()[3]
    model = symmetric_scene(lat, nrot=0.0, twist=0.0, cut="thesis")
    q = model.initial_state(0, 0.5)
    a, b = model.energies(q)["non_overlap"], model.energies(map_state(q, perm, mirror))["non_overlap"]
    assert abs(float(a - b)) > 1e-3 * float(a)


def test_prism_cut_is_independent_of_vertex_order():
    lat = tb.HexagonalLattice(1, 4, L)
    other = tb.HexagonalLattice(1, 4, L)
    other.cells = lat.cells[:, [1, 2, 0]].clone()  # each triangle listed from its next vertex
    q = tb.Model(lat).initial_state(3, 0.5)
    for cut, same in (("achiral", True), ("thesis", False)):
        a = float(tb.Model(lat, [tb.NonOverlap(0.05, 1.3, cut=cut)]).energy(q))
        b = float(tb.Model(other, [tb.NonOverlap(0.05, 1.3, cut=cut)]).energy(q))
        assert (abs(a - b) <= 1e-13 * a) == same, (cut, a, b)


@pytest.mark.slow  # 30 s on the shared machine
def test_mirror_of_a_minimum_is_a_minimum_with_the_same_energy():
    """Solved to gtol 1e-8 (L-BFGS stalls near 2.5e-9 RMS on this scene)."""
    lat = tb.AxisymmetricLattice(2, 6, 6, L)
    i, j = lat.ij[:, 0], lat.ij[:, 1]
    perm = i * 6 + (-j) % 6
    model = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.5), tb.NonOverlap(0.01, 4.0), tb.AxialLoad(0.05),
                           tb.RadialPinchLoad(0.3)], boundary=[tb.ClampedJoint(), tb.Pinned(100.0)])
    res = tb.minimize(model, model.initial_state(0), method="scipy", gtol=1e-8)
    assert res.converged
    qm = map_state(res.q, perm, "z")
    e, g = model.energy_and_grad(qm)
    assert float(e) == pytest.approx(float(res.energy), rel=1e-13)
    _, g0 = model.energy_and_grad(res.q)
    assert float(tb.grad_rms(g)) == pytest.approx(float(tb.grad_rms(g0)), rel=1e-9)  # the gradient maps too
    again = tb.minimize(model, qm, method="scipy", gtol=1e-8)
    assert float(res.energy) - float(again.energy) < 1e-12 * abs(float(res.energy))
