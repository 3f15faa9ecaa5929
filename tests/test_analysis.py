"""Behaviour measures and classify (torchbundle.analysis) on states with known answers."""
import math

import pytest
import torch

import torchbundle as tb
from torchbundle.analysis import measures as M
from torchbundle.analysis import classify, classify_positions, Thresholds


def nodes(lattice, yz_of_k, x_scale=1.0):
    """Nodes (F, n+1, 3) with x = k r x_scale and (y, z) = yz_of_k(k, p0) + axis, p0 (F, 2)."""
    n, r = lattice.n, lattice.r
    p0 = lattice.base[:, 1:] - lattice.axis
    k = torch.arange(n + 1, dtype=torch.float64)
    x = torch.zeros(lattice.num_filaments, n + 1, 3, dtype=torch.float64)
    x[..., 0] = k * r * x_scale
    x[..., 1:] = yz_of_k(k[None, :, None], p0[:, None, :]) + lattice.axis
    return x


def rotate(p, ang):
    c, s = torch.cos(ang), torch.sin(ang)
    return torch.stack((c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]), -1)


@pytest.fixture
def asm():
    return tb.AxisymmetricLattice(3, 6, 10, 5.0, radius=1.5)


def test_reference_state_measures_are_zero(asm):
    x = asm.reference_positions()
    assert torch.allclose(M.end_shortening(x, asm), torch.zeros(18, dtype=torch.float64))
    assert float(M.max_deflection(x, asm).max()) == 0
    assert float(M.pinch_depth(x, asm)[1]) == pytest.approx(0.0, abs=1e-15)
    assert not bool(M.breakthrough(x, asm, 0.0))
    assert classify_positions(asm, x).label == "straight"


@pytest.mark.parametrize("lattice", [tb.AxisymmetricLattice(3, 6, 10, 5.0, radius=1.5),
                                     tb.CartesianLattice(3, 4, 10, 5.0, width=2.0),
                                     tb.HexagonalLattice(2, 10, 5.0)])
def test_uniform_twist_is_measured_exactly(lattice):
    psi = 0.3  # end layer rotated by psi, linear in k: a rigid rotation per layer
    n = lattice.n
    x = nodes(lattice, lambda k, p0: rotate(p0, psi * k[..., 0] / n))
    prof = M.twist_profile(x, lattice)
    assert torch.allclose(prof, psi * torch.arange(n + 1, dtype=torch.float64) / n, atol=1e-12)
    mean, mx = M.global_twist(x, lattice)
    assert float(mean) == pytest.approx(psi / 2, rel=1e-12) and float(mx) == pytest.approx(psi, rel=1e-12)
    hand = M.handedness(x, lattice).tolist()
    ring = M.ring_index(lattice)
    on_axis_only = [r for r in range(len(hand)) if bool((M.reference_radius(lattice)[ring == r] < 1e-12).all())]
    assert all(h == (0 if r in on_axis_only else 1) for r, h in enumerate(hand))
    # rigid rotation: no non-affine deflection, not buckled, labelled rotated
    assert float(M.nonaffine_deflection(x, lattice).abs().max()) < 1e-12
    c = classify_positions(lattice, x)
    assert c.label == "rotated" and c.measures[0]["buckled_fraction_interior"] == 0
    # clockwise twist gives the opposite handedness
    xm = nodes(lattice, lambda k, p0: rotate(p0, -psi * k[..., 0] / n))
    assert int(M.handedness(xm, lattice)[-1]) == -1


def test_pure_radial_pinch(asm):
    a, n = 0.2, asm.n
    x = nodes(asm, lambda k, p0: (1 - a * torch.sin(math.pi * k / n)) * p0)
    prof = M.pinch_profile(x, asm)
    assert torch.allclose(prof, a * torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n), atol=1e-12)
    dr, dt = M.radial_tangential(x, asm)
    rho0 = M.reference_radius(asm)
    assert torch.allclose(dr.amin(-1), -a * rho0, atol=1e-12) and float(dt.abs().max()) < 1e-12
    _, code = M.buckling_direction(x, asm)
    assert (code == -1).all()  # all inward, radially
    assert (M.mean_radius(x, asm) < rho0).all() and not bool(M.breakthrough(x, asm, 0.0))
    assert float(M.twist_profile(x, asm).abs().max()) < 1e-12
    assert classify_positions(asm, x).label == "pinched"


def test_cartesian_face_pinch():
    lat = tb.CartesianLattice(3, 3, 8, 4.0, width=2.0, height=1.0)
    a = 0.1
    x = nodes(lat, lambda k, p0: (1 - a * torch.sin(math.pi * k / lat.n)) * p0)  # uniform compression
    assert float(M.pinch_depth(x, lat)[1]) == pytest.approx(a, rel=1e-12)
    assert classify_positions(lat, x).label == "pinched"


def test_single_buckled_filament():
    lat = tb.CartesianLattice(1, 1, 20, 2.0)
    A, delta = 0.15, 0.03
    x = nodes(lat, lambda k, p0: torch.cat((A * torch.sin(math.pi * k / lat.n), 0 * k), -1) + 0 * p0,
              x_scale=1 - delta)
    assert float(M.end_shortening(x, lat)[0]) == pytest.approx(delta, rel=1e-12)
    assert float(M.max_deflection(x, lat)[0]) == pytest.approx(A, rel=1e-12)
    c = classify_positions(lat, x)
    assert c.label == "internal_buckling" and c.measures[0]["max_deflection"] == pytest.approx(A)
    straight = nodes(lat, lambda k, p0: 0 * k * p0)
    assert classify_positions(lat, straight).label == "straight"


def test_buckling_direction_radial_and_tangential(asm):
    n = asm.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    _, er, et = M.frame(asm)
    x = asm.reference_positions().clone()
    f_out, f_ccw, f_cw = 3, 7, 12
    x[f_out, :, 1:] += 0.1 * bump[:, None] * er[f_out]
    x[f_ccw, :, 1:] += 0.1 * bump[:, None] * et[f_ccw]
    x[f_cw, :, 1:] -= 0.1 * bump[:, None] * et[f_cw]
    ang, code = M.buckling_direction(x, asm)
    assert code[f_out] == 1 and code[f_ccw] == 2 and code[f_cw] == -2 and code[0] == 0
    assert float(ang[f_out]) == pytest.approx(0.0, abs=1e-12)
    assert float(ang[f_ccw]) == pytest.approx(math.pi / 2) and float(ang[f_cw]) == pytest.approx(-math.pi / 2)


def test_breakthrough_spoke_axisymmetric(asm):
    n = asm.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    _, er, _ = M.frame(asm)
    j = 2
    spoke = [i * asm.m + j for i in range(asm.l)]
    x = asm.reference_positions().clone()
    for f in spoke[:-1]:
        x[f, :, 1:] += 0.2 * bump[:, None] * er[f]
    assert not bool(M.breakthrough(x, asm))  # the outer filament of the spoke has not moved out
    x[spoke[-1], :, 1:] += 0.2 * bump[:, None] * er[spoke[-1]]
    lines = M.breakthrough_lines(x, asm)
    assert lines.tolist() == [i == j for i in range(asm.m)]
    assert classify_positions(asm, x).label == "breakthrough"
    assert classify_positions(asm, x).measures[0]["breakthrough_lines"] == [j]
    # a margin (in lattice spacings, here 0.5) larger than the mean excess 0.2·(2/π)·n/(n+1) turns it off
    assert bool(M.breakthrough(x, asm, margin=0.2)) and not bool(M.breakthrough(x, asm, margin=0.3))
    # uniform swelling meets the literal criterion on every spoke, but is not localised: not breakthrough
    swell = nodes(asm, lambda k, p0: (1 + 0.3 * torch.sin(math.pi * k / n)) * p0)
    assert bool(M.breakthrough_lines(swell, asm).all())
    c = classify_positions(asm, swell)
    assert c.label != "breakthrough" and c.measures[0]["breakthrough_lines_literal"] == asm.m


def test_breakthrough_cartesian_half_column():
    lat = tb.CartesianLattice(3, 3, 8, 4.0)
    n = lat.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    x = lat.reference_positions().clone()
    # column j = 1: the middle and top filaments (i = 1, 2) move out through the top face
    for i in (1, 2):
        x[i * 3 + 1, :, 2] += 0.1 * bump
    lines = M.breakthrough_lines(x, lat)  # top (3 columns), bottom (3), right (3 rows), left (3)
    assert lines.shape == (12,) and lines.tolist() == [j == 1 for j in range(12)]
    x[1 * 3 + 1, :, 2] -= 0.2 * bump  # the middle one goes down instead: no line
    assert not bool(M.breakthrough(x, lat))


def test_alternating_rings_torsional_buckling():
    lat = tb.AxisymmetricLattice(4, 8, 12, 6.0)
    n = lat.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    _, _, et = M.frame(lat)
    x = lat.reference_positions().clone()
    ring = M.ring_index(lat)
    for f in range(lat.num_filaments):
        if int(ring[f]) < lat.l - 1:  # interior rings buckle tangentially, alternating direction
            sign = 1.0 if int(ring[f]) % 2 == 0 else -1.0
            x[f, :, 1:] += sign * 0.08 * bump[:, None] * et[f]
    c = classify_positions(lat, x)
    assert c.label == "torsional_buckling" and c.alternating[0]
    assert c.measures[0]["ring_handedness"] == [1, -1, 1, 0]
    # same direction in every ring: still torsional, not alternating
    y = lat.reference_positions().clone()
    for f in range(lat.num_filaments):
        if int(ring[f]) < lat.l - 1:
            y[f, :, 1:] += 0.08 * bump[:, None] * et[f] * (1 + int(ring[f]))
    c2 = classify_positions(lat, y)
    assert c2.label == "torsional_buckling" and not c2.alternating[0]


@pytest.mark.parametrize("tangential, label", [(7, "internal_buckling"), (8, "torsional_buckling"),
                                               (9, "torsional_buckling")])
def test_torsional_from_exactly_half_the_buckled_filaments_tangential(tangential, label):
    """Thresholds.tangential = 0.5 is met with equality by the calibrated Figure 8.3 (alternating
    rings, exactly half tangential), so the rule is ``>=``: of the 16 interior filaments, all
    buckled, ``tangential`` move along ê_t and the rest along ê_r (issue 23 item 21)."""
    lat = tb.AxisymmetricLattice(3, 8, 12, 6.0)
    n = lat.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    _, er, et = M.frame(lat)
    interior = torch.nonzero(~lat.boundary).flatten()
    assert len(interior) == 16
    x = lat.reference_positions().clone()
    for i, f in enumerate(interior.tolist()):
        sign = 1.0 if i % 2 == 0 else -1.0  # alternate senses, so no ring turns or swells as a whole
        x[f, :, 1:] += sign * 0.08 * bump[:, None] * (et[f] if i < tangential else er[f])
    c = classify_positions(lat, x)
    m = c.measures[0]
    assert m["buckled_fraction_interior"] == 1.0 and m["tangential_fraction"] == tangential / 16
    assert c.label == label


def test_ring_index():
    assert M.ring_index(tb.AxisymmetricLattice(3, 5, 4, 1.0)).tolist() == sum([[i] * 5 for i in range(3)], [])
    cart = M.ring_index(tb.CartesianLattice(3, 4, 4, 1.0)).tolist()
    assert cart == [1, 1, 1, 1, 1, 0, 0, 1, 1, 1, 1, 1]
    hexa = M.ring_index(tb.HexagonalLattice(2, 4, 1.0)).tolist()
    assert hexa[0] == 0 and sorted(set(hexa)) == [0, 1, 2] and hexa.count(2) == 12


def small_cartesian(nx=0.0, ny=0.0):
    lat = tb.CartesianLattice(3, 3, 6, 3.0)
    # coefficients chosen for the thesis's per-node form (docs/model-physics.md §1)
    return tb.Model(lat, [tb.Bending(1, 10), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0, cut="thesis"), tb.AxialLoad(nx),
                          tb.PinchLoad(ny, ny)], [tb.Pinned(1000.0)], scaling="thesis")


def test_classify_solved_pinched_and_buckled_cartesian():
    m = small_cartesian(ny=0.05)
    r = tb.minimize(m, m.initial_state(0), method="scipy")
    assert bool(r.converged)
    c = classify(m, r.q)
    assert c.label == "pinched" and c.measures[0]["pinch_depth_max"] > 0.015
    m2 = small_cartesian(nx=3.0)
    r2 = tb.minimize(m2, m2.initial_state(0), method="scipy")
    c2 = classify(m2, r2.q)
    assert c2.label in ("breakthrough", "internal_buckling")
    assert c2.measures[0]["end_shortening_max"] > 0.1
    # batch: one label per scene, JSON-serialisable
    both = classify(m, torch.stack([r.q, r2.q]))
    assert both.labels == [c.label, c2.label] and both.batched
    import json
    json.dumps(both.to_dict())
    json.dumps(c.to_dict())


def test_classify_bad_inputs(asm):
    m = tb.Model(asm, [tb.Bending(1, 10)])
    with pytest.raises(TypeError, match="unknown threshold"):
        classify(m, m.reference_state(), bukle=0.1)
    with pytest.raises(ValueError, match="buckle must be a finite number >= 0"):
        Thresholds(buckle=-1)
    with pytest.raises(TypeError, match="thresholds must be a Thresholds"):
        classify(m, m.reference_state(), {"buckle": 1})
    with pytest.raises(TypeError, match="model must be a torchbundle Model"):
        classify(asm, m.reference_state())
    with pytest.raises(ValueError, match="q must have shape"):
        classify(m, torch.zeros(2, 3, 4, dtype=torch.float64))
    with pytest.raises(ValueError, match="x must have shape"):
        M.end_shortening(torch.zeros(18, 3, 3, dtype=torch.float64), asm)
    with pytest.raises(TypeError, match="lattice must be a torchbundle Lattice"):
        M.end_shortening(asm.reference_positions(), "asm")
    with pytest.raises(ValueError, match="batch"):
        classify(m, m.reference_state([2])).label


def test_cli_summary_carries_label_and_measures(tmp_path):
    import json

    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[
            "lattice.l=2", "lattice.m=4", "lattice.n=6", "lattice.length=4", "loads.nx=0.0", "loads.np=0.3",
            "solver.gtol=1e-5", "solver.time_limit=null", "render=off", f"outdir={tmp_path}",
            # a fixed material, so the test does not follow the calibrated defaults
            "material=thesis_per_node", "material.b_int=1.0", "material.b_ext=10.0", "material.k=0.01", "material.c1=1e-3", "material.c2=1.0",
            "material.c3=1000.0", "bc=clamped_clamped"])
    s = cli.run(cfg)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert s["label"] == on_disk["label"] == "pinched"
    assert on_disk["measures"]["pinch_depth_max"] > 0.01 and on_disk["alternating"] is False


def test_cartesian_pinch_with_bulging_interior_is_not_breakthrough():
    # faces pushed in more than the interior (a non-uniform squeeze): the faces move
    # inward, so no half-column crosses its face (the non-affine part is not used here)
    lat = tb.CartesianLattice(5, 5, 8, 4.0)
    n = lat.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    x = lat.reference_positions().clone()
    p0 = lat.base[:, 1:] - lat.axis
    squeeze = 0.3 * (p0.abs() / 0.5) ** 3  # strongest at the faces
    x[..., 1:] -= (torch.sign(p0) * squeeze)[:, None, :] * bump[None, :, None]
    assert not bool(M.breakthrough(x, lat, 0.0))
    assert classify_positions(lat, x).label != "breakthrough"
    rot = nodes(lat, lambda k, p0: rotate(p0, 0.4 * k[..., 0] / n))
    assert float(M.derotated_deflection(rot, lat).abs().max()) < 1e-12


def test_sheath_turned_more_than_interior_is_rotated_not_torsional(asm):
    # a rotation load turns the sheath; the interior follows less (a differential, non-affine twist)
    n = asm.n
    ring = M.ring_index(asm)
    frac = torch.where(asm.boundary, 1.0, 0.4).to(torch.float64)
    x = nodes(asm, lambda k, p0: rotate(p0, 0.3 * frac[:, None] * torch.sin(math.pi * k[..., 0] / n)))
    c = classify_positions(asm, x)
    assert c.measures[0]["buckled_fraction_interior"] > 0  # the interior does deflect on its own
    assert c.label == "rotated" and c.measures[0]["twist_boundary"] > c.measures[0]["twist_interior"] > 0
    # the same twist inside a still sheath is torsional buckling
    frac2 = torch.where(asm.boundary, 0.0, 1.0).to(torch.float64) * (1 + ring.to(torch.float64))
    y = nodes(asm, lambda k, p0: rotate(p0, 0.1 * frac2[:, None] * torch.sin(math.pi * k[..., 0] / n)))
    assert classify_positions(asm, y).label == "torsional_buckling"


# -- the pinched rule: a pinch that squeezes the interior affinely is not a buckle (issue 13 item 5) --
def test_affine_squeeze_measure():
    for lat in (tb.AxisymmetricLattice(4, 8, 12, 6.0), tb.CartesianLattice(5, 5, 12, 6.0)):
        n = lat.n
        bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
        # an unequal squeeze in y and z (a face pinch with N_y != N_z) is affine too
        x = nodes(lat, lambda k, p0: p0 * (1 - torch.tensor([0.1, 0.2], dtype=torch.float64)
                                             * torch.sin(math.pi * k / n)))
        ratio, strain, res = M.affine_squeeze(x, lat)
        assert float(ratio) < 1e-12 and float(res.abs().max()) < 1e-12
        assert torch.allclose(strain, -0.15 * bump, atol=1e-12)
        # a turn of each section is no squeeze, whatever its size
        x = nodes(lat, lambda k, p0: rotate(p0, 0.05 * torch.sin(math.pi * k[..., 0] / n)))
        ratio, strain, _ = M.affine_squeeze(x, lat)
        assert float(ratio) > 0.99 and float(strain.abs().max()) < 2e-3
    lat = tb.AxisymmetricLattice(4, 8, 12, 6.0)
    assert float(M.affine_squeeze(lat.reference_positions(), lat)[0]) == 0.0


def squeezed_sheath(lat, sheath=0.3, interior=0.1):
    """The sheath squeezed radially by ``sheath`` of its radius at mid-length, the interior by
    ``interior``: a pinch (the loaded sheath moves most), affine inside, not across the sheath."""
    n = lat.n
    s = torch.where(lat.boundary, sheath, interior).to(torch.float64)
    return nodes(lat, lambda k, p0: (1 - s[:, None, None] * torch.sin(math.pi * k / n)) * p0)


def test_pinch_squeezing_the_interior_affinely_is_pinched_not_a_buckle():
    lat = tb.AxisymmetricLattice(4, 8, 12, 6.0)
    x = squeezed_sheath(lat)
    c = classify_positions(lat, x)
    m = c.measures[0]
    # the whole-section linear fit cannot follow both strains: the old rule saw a buckle
    assert m["max_nonaffine_deflection_interior"] > Thresholds().buckle * lat.length
    # ... a radial one: every buckled filament's largest deflection is along its radius
    old = classify_positions(lat, x, affine=0.0)
    assert old.label == "internal_buckling" and old.measures[0]["tangential_fraction"] == 0.0
    assert c.label == "pinched" and m["affine_squeeze_residual"] < 1e-12 and m["squeeze_strain_min"] < -0.09
    # the Cartesian face pinch of Figure 6.1, faces squeezed more than the interior
    cart = tb.CartesianLattice(5, 5, 12, 6.0)
    assert classify_positions(cart, squeezed_sheath(cart)).label == "pinched"


def test_buckled_interior_inside_a_pinch_is_internal_buckling():
    lat = tb.AxisymmetricLattice(4, 8, 12, 6.0)
    n = lat.n
    bump = torch.sin(math.pi * torch.arange(n + 1, dtype=torch.float64) / n)
    x = squeezed_sheath(lat)
    g = torch.Generator().manual_seed(1)
    p0, er, et = M.frame(lat)
    kick = torch.randn(lat.num_filaments, 2, generator=g, dtype=torch.float64) * 0.1
    kick = kick - 0.9 * (kick * er).sum(-1, keepdim=True) * er  # mostly not along the radius ...
    kick = kick + 0.1 * er  # ... and outward: filaments bunching on their own, not a squeeze
    x[~lat.boundary, :, 1:] += kick[~lat.boundary][:, None, :] * bump[None, :, None]
    c = classify_positions(lat, x)
    assert c.measures[0]["affine_squeeze_residual"] > 0.5
    # which of the two buckles: at mid-length each interior filament has moved by its kick and the
    # squeeze (-0.1 p0); 15 of the 24 mainly tangentially, so torsional (>= half, Thresholds.tangential)
    d = (kick - 0.1 * p0)[~lat.boundary]
    mostly_tangential = (d * et[~lat.boundary]).sum(-1).abs() > (d * er[~lat.boundary]).sum(-1).abs()
    assert int(mostly_tangential.sum()) == 15 and c.measures[0]["buckled_fraction_interior"] == 1.0
    assert c.measures[0]["tangential_fraction"] == 15 / 24 and c.label == "torsional_buckling"
    # ... and a filament bent radially on its own, one per ring, is internal buckling
    y = squeezed_sheath(lat)
    ring = M.ring_index(lat)
    for r in range(lat.l - 1):
        f = int(torch.nonzero(ring == r)[0])
        y[f, :, 1:] += 0.4 * er[f] * bump[:, None]
    cy = classify_positions(lat, y)
    assert cy.label == "internal_buckling" and cy.measures[0]["affine_squeeze_residual"] > 0.5
    # a squeeze that shortens the interior filaments is a buckle (thesis 6.1), affine or not
    z = squeezed_sheath(lat)
    z[..., 0] *= 0.95
    assert classify_positions(lat, z).label != "pinched"


def test_rings_turning_inside_a_pinch_stay_torsional():
    lat = tb.AxisymmetricLattice(4, 8, 12, 6.0)
    n = lat.n
    ring = M.ring_index(lat)
    sign = torch.where(ring % 2 == 0, 1.0, -1.0).to(torch.float64)
    # alternating senses, each ring's turn (0.2 rad) moving it more than the squeeze (0.1 of its radius):
    # the buckling direction is read from the whole deflection (classify's "tangential" rule)
    turn = torch.where(lat.boundary, 0.0, 0.2).to(torch.float64) * sign
    s = torch.where(lat.boundary, 0.3, 0.1).to(torch.float64)
    x = nodes(lat, lambda k, p0: rotate((1 - s[:, None, None] * torch.sin(math.pi * k / n)) * p0,
                                        turn[:, None] * torch.sin(math.pi * k[..., 0] / n)))
    c = classify_positions(lat, x)
    assert c.label == "torsional_buckling" and c.alternating[0]
    assert c.measures[0]["affine_squeeze_residual"] > 0.5
    # one sense in every interior ring, by the same angle: the interior turns rigidly inside
    # a still sheath; a turn is not a squeeze, so it stays torsional too
    one = torch.where(lat.boundary, 0.0, 0.2).to(torch.float64)
    y = nodes(lat, lambda k, p0: rotate((1 - s[:, None, None] * torch.sin(math.pi * k / n)) * p0,
                                        one[:, None] * torch.sin(math.pi * k[..., 0] / n)))
    cy = classify_positions(lat, y)
    assert cy.label == "torsional_buckling" and not cy.alternating[0]


def test_solved_radial_pinch_is_pinched_not_internal_buckling():
    """A real solve (the 2026 per-node calibration, material=thesis_per_node, a 3x8 bundle, N_p = 0.3, no axial
    load): the sheath moves in 7.7% and the interior follows affinely (residual 0.05 of its
    deflection), more than the whole-section linear fit can follow (non-affine 0.011 > 0.005 L):
    the old rules called it internal buckling."""
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=["material=thesis_per_node", "lattice.length=1.4",
                                                       "lattice.l=3", "lattice.m=8", "lattice.n=8", "loads.nx=0",
                                                       "loads.np=0.3", "render=off"])
    m = cli.build_model(cfg)
    r = tb.minimize(m, m.initial_state(0), method="auto", gtol=1e-6)
    assert r.status == "converged"
    c = classify(m, r.q)
    mm = c.measures[0]
    assert c.label == "pinched" and mm["affine_squeeze_residual"] < 0.1 and mm["pinch_depth_max"] > 0.05
    assert mm["max_nonaffine_deflection_interior"] > Thresholds().buckle * m.lattice.length
    assert classify(m, r.q, affine=0.0).label == "internal_buckling"
