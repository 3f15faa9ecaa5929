"""Measured cross-sections and uniform packing (thesis 7.4; docs/model.md §2):
the triangulated and hexagonal lattices under every term, boundary
condition, solver, render and analysis measure, unchanged."""
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import reference as ref
import torchbundle as tb
from test_containment import loop_containment
from test_energy import loop_energy
from torchbundle import testing as tbt

ROOT = Path(__file__).resolve().parent.parent
CSV = ROOT / "torchbundle" / "conf" / "data" / "jittered_fascicle.csv"


def fascicle(n=4, length=2.0):
    from torchbundle.app.cli import read_points

    pts, stiff = read_points(CSV)
    return tb.TriangulatedLattice(pts, n, length, stiff=stiff)


def inner_fascicle(n=3, length=1.5):
    """The shipped fascicle's inner 19 axons (its first two jittered rings)."""
    from torchbundle.app.cli import read_points

    return tb.TriangulatedLattice(read_points(CSV)[0][:19], n, length)


LATTICES = {
    "hexagonal": lambda: tb.HexagonalLattice(2, 3, 1.5, spacing=0.5),
    "fascicle": lambda: fascicle(3, 1.5),
    "inner_fascicle": inner_fascicle,
}


# -- the hexagonal patch -------------------------------------------------------
@pytest.mark.parametrize("rings", [1, 2, 3, 4])
def test_hexagonal_counts(rings):
    """1 + 3r(r+1) filaments, 6r on the hull; the patch's triangulation has
    6r² unit triangles and 3r(3r+1) edges, every edge one spacing long."""
    s = 0.3
    lat = tb.HexagonalLattice(rings, 3, 1.0, spacing=s)
    assert lat.num_filaments == 1 + 3 * rings * (rings + 1)
    assert int(lat.boundary.sum()) == 6 * rings
    assert torch.equal(lat.stiff, lat.boundary)
    assert lat.cells.shape == (6 * rings ** 2, 3)
    assert lat.pairs.shape == (3 * rings * (3 * rings + 1), 2)
    yz = lat.base[:, 1:]
    d = torch.linalg.vector_norm(yz[lat.pairs[:, 0]] - yz[lat.pairs[:, 1]], dim=-1)
    assert torch.allclose(d, torch.full_like(d, s), rtol=1e-12)
    assert torch.allclose(lat.axis, torch.zeros(2, dtype=torch.float64), atol=1e-14)
    assert lat.kind == "triangulated" and (lat.ij == -1).all()
    # hull filaments sit on the hexagon of circumradius rings * spacing
    rho = torch.linalg.vector_norm(yz[lat.boundary], dim=-1)
    apothem = rings * s * math.cos(math.pi / 6)
    assert bool((rho <= rings * s + 1e-12).all() and (rho >= apothem - 1e-12).all())


def test_cells_counter_clockwise_and_prism_volumes():
    """Every triangle is counter-clockwise, and each of the 3 tetrahedra a
    prism slice is cut into has reference volume (triangle area) r / 3."""
    for make in LATTICES.values():
        lat = make()
        p = lat.base[:, 1:][lat.cells]  # (C, 3, 2)
        e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
        area = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
        assert bool((area > 0).all())
        # the thesis's cut has 3 tetrahedra per prism slice, the achiral one 12 (all six cuts), each A r / 3
        for cut, T in (("thesis", 3), ("achiral", 12)):
            model = tb.Model(lat, [tb.NonOverlap(1.0, 1.0, cut=cut)])
            v0 = model.term("non_overlap").v0.reshape(lat.cells.shape[0], lat.n, T)
            assert torch.allclose(v0, (area * lat.r / 3)[:, None, None].expand_as(v0), rtol=1e-12)


def test_fascicle_data_file():
    """The shipped cross-section is what its generating script makes."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make", ROOT / "experiments/data/make_jittered_fascicle.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    lat = fascicle()
    assert np.allclose(lat.points, mod.jittered_fascicle(), atol=1e-6)
    assert lat.num_filaments == 61 and "not measured data" in CSV.read_text().splitlines()[0]


# -- every term against the loop reference ---------------------------------------
def rotation_loop(x, base, boundary, axis, nrot):
    E = 0.0
    for f in np.nonzero(boundary)[0]:
        a = math.atan2(base[f, 2] - axis[1], base[f, 1] - axis[0])
        e = np.array([0.0, -math.sin(a), math.cos(a)])
        E -= nrot * sum(e @ (x[f, k] - base[f]) for k in range(1, x.shape[1]))
    return E


def terms():
    return [tb.Bending(0.3, 2.0), tb.Springs(0.7, k_diag=0.4), tb.NonOverlap(0.05, 1.3), tb.AxialLoad(0.6),
            tb.RadialPinchLoad(0.35), tb.RotationLoad(0.2), tb.Containment(3.0, margin=0.0), tb.Pinned(3.0, twist=0.3),
            tb.Clamped(2.0), tb.ClampedJoint()]


@pytest.mark.parametrize("kind", LATTICES)
def test_every_term_matches_loop_reference(kind):
    lat = LATTICES[kind]()
    # the loops are the thesis's per-node form with its cut (per-length and achiral: test_physics.py)
    ts = [tb.NonOverlap(0.05, 1.3, cut="thesis") if isinstance(t, tb.NonOverlap) else t for t in terms()]
    model = tb.Model(lat, ts, scaling="thesis")
    base, axis, boundary = lat.base.numpy(), lat.axis.numpy(), lat.boundary.numpy()
    for seed in range(2):
        q = tbt.random_state(model, seed)
        q[:, lat.boundary] *= 0.3  # keep the sheath star-shaped (docs/containment.md)
        x = ref.nodes(q.numpy(), base, lat.n, lat.length)
        got = model.energies(q)
        for name, value in got.items():
            if name == "rotation":
                expected = rotation_loop(x, base, boundary, axis, 0.2)
            elif name == "containment":
                expected = loop_containment(x, base, boundary, 3.0)
            else:
                expected = loop_energy(name, lat, q)
            assert value.item() == pytest.approx(expected, rel=1e-11, abs=1e-12), name


@pytest.mark.parametrize("index", range(10))
def test_gradcheck_every_term_on_a_jittered_cross_section(index):
    term = terms()[index]
    tbt.assert_gradients(term, lattice=inner_fascicle(), seeds=(0,))


def test_pinch_load_refuses_a_triangulated_lattice():
    with pytest.raises(ValueError, match="PinchLoad cannot be used on a triangulated lattice; it supports: cartesian"):
        tb.Model(LATTICES["hexagonal"](), [tb.PinchLoad(0.1, 0.1)])


def test_bad_points():
    with pytest.raises(ValueError, match=r"points must have shape \(F, 2\)"):
        tb.TriangulatedLattice(np.zeros((4, 3)), 3, 1.0)
    with pytest.raises(ValueError, match="points cannot be triangulated"):
        tb.TriangulatedLattice([[0, 0], [1, 1], [2, 2]], 3, 1.0)
    with pytest.raises(ValueError, match="rings must be >= 1"):
        tb.HexagonalLattice(0, 3, 1.0)


# -- solvers, renders, analysis ----------------------------------------------------
def scene(lat, nx):
    return tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(nx),
                          tb.RadialPinchLoad(0.02)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])


def test_solvers_agree_on_the_hexagonal_bundle():
    lat = tb.HexagonalLattice(1, 6, 3.0, spacing=0.3)
    model = scene(lat, 0.5)
    q0 = model.initial_state(0)
    results = [tb.minimize(model, q0, method=m, gtol=1e-7) for m in ("lbfgs", "scipy")]
    batch = tb.minimize(model, model.initial_state([0, 1]), method="batched", gtol=1e-7)
    assert all(bool(r.converged) for r in results) and bool(batch.converged.all())
    energies = [r.energy.item() for r in results] + batch.energy.tolist()
    assert max(energies) - min(energies) < 1e-9 * abs(energies[0]) + 1e-10
    # The pinch pulls the hull inward, the interior follows: the centre filament stays on the axis.
    x = model.positions(results[1].q)
    rho_hull = torch.linalg.vector_norm(x[lat.boundary, 1:, 1:], dim=-1)
    assert bool((rho_hull < 0.3).all())
    assert torch.linalg.vector_norm(x[0, :, 1:], dim=-1).max().item() < 1e-4


def test_analysis_measures_and_render(tmp_path):
    from torchbundle.render import OffscreenUnavailable, render_views, write_vtm

    lat = fascicle(6, 3.0)
    model = scene(lat, 0.3)
    res = tb.minimize(model, model.initial_state(0), method="scipy", gtol=1e-6)
    assert bool(res.converged)
    x = model.positions(res.q)
    short = tb.analysis.end_shortening(x, lat)
    assert short.shape == (61,) and bool(torch.isfinite(short).all())
    rings = tb.analysis.ring_index(lat)
    assert rings.shape == (61,) and int(rings[lat.boundary].min()) == int(rings.max())
    label = tb.analysis.classify(model, res.q)
    assert label is not None
    assert write_vtm(tmp_path / "b.vtm", model, res.q).is_file()
    try:
        paths = render_views(model, res.q, tmp_path)
    except OffscreenUnavailable as exc:  # pragma: no cover - machines without EGL/OSMesa
        pytest.skip(str(exc))
    assert paths["png"].stat().st_size > 1000


@pytest.mark.slow  # ~45 s: composes and solves the measured cross-section
def test_cross_section_experiment_builds_from_its_config(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[
            "experiment=cross_section/jittered_fascicle", "lattice.n=4", "solver.max_iter=20", "render=off",
            f"outdir={tmp_path}"])
    assert cfg.lattice._target_ == "torchbundle.app.cli.triangulated_lattice"
    model = cli.build_model(cfg)
    assert model.lattice.num_filaments == 61 and model.lattice.n == 4
    summary = cli.run(cfg)
    assert (tmp_path / "summary.json").is_file() and "energies" in summary


def test_hexagonal_lattice_option_of_the_cli():
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=["lattice=hexagonal", "lattice.rings=3", "lattice.n=5"])
    lat = cli.build_lattice(cfg)
    assert isinstance(lat, tb.HexagonalLattice) and lat.num_filaments == 37 and lat.spacing == 0.25
    model = cli.build_model(cfg)
    assert "radial_pinch" in [t.name for t in model.terms]
    assert torch.isfinite(model.energy(model.initial_state(0)))
