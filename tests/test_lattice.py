import math

import numpy as np
import pytest
import torch

import torchbundle as tb


def test_cartesian_layout():
    lat = tb.CartesianLattice(3, 4, 5, 2.0, width=1.5, height=1.0)
    assert lat.num_filaments == 12 and lat.n == 5 and lat.r == pytest.approx(0.4)
    # f = (i-1)*m + (j-1), base = (0, (j-1)W/(m-1), (i-1)H/(l-1))
    f = 1 * 4 + 2  # i=2, j=3
    assert torch.allclose(lat.base[f], torch.tensor([0.0, 2 * 0.5, 0.5], dtype=torch.float64))
    assert lat.pairs.shape == (3 * 3 + 2 * 4, 2)
    assert lat.cells.shape == (2 * 3, 4)
    assert lat.cells[0].tolist() == [0, 1, 4, 5]
    interior = [i * 4 + j for i in (1,) for j in (1, 2)]
    assert not lat.stiff[interior].any() and lat.stiff.sum() == 10
    assert lat.face_y[3] == 1 and lat.face_y[0] == -1 and lat.face_z[8] == 1 and lat.face_z[1] == -1
    # corner (i=1, j=1): bottom and left faces
    assert lat.tangent[0].tolist() == [0.0, 1.0, -1.0]


def test_single_filament_and_row():
    one = tb.CartesianLattice(1, 1, 8, 1.0)
    assert one.num_filaments == 1 and one.pairs.shape[0] == 0 and one.cells.shape[0] == 0
    assert one.base.abs().sum() == 0
    row = tb.CartesianLattice(1, 5, 8, 1.0)
    assert row.pairs.shape[0] == 4 and row.cells.shape[0] == 0
    assert torch.all(row.base[:, 2] == 0)


def test_axisymmetric_layout():
    lat = tb.AxisymmetricLattice(5, 15, 10, 24.0, radius=2.0)
    assert lat.num_filaments == 75
    assert lat.pairs.shape[0] == 5 * 15 + 4 * 15
    assert lat.cells.shape == (4 * 15, 4)
    rho = torch.linalg.vector_norm(lat.base[:, 1:], dim=-1).reshape(5, 15)
    assert torch.allclose(rho, (torch.arange(1, 6, dtype=torch.float64) * 2 / 5)[:, None].expand(5, 15))
    assert lat.stiff.reshape(5, 15)[-1].all() and not lat.stiff.reshape(5, 15)[:-1].any()
    # the ring closes: (i, m) pairs with (i, 1)
    assert [0, 14] in lat.pairs.tolist() or [14, 0] in lat.pairs.tolist()
    a = 2 * math.pi * 3 / 15
    assert torch.allclose(lat.tangent[4 * 15 + 3], torch.tensor([0, -math.sin(a), math.cos(a)], dtype=torch.float64))


def test_reference_tetrahedron_volumes_cartesian():
    lat = tb.CartesianLattice(3, 4, 6, 3.0, width=1.5, height=0.9)
    term = tb.NonOverlap(1.0, 1.0)
    tb.Model(lat, [term])
    dy, dz = 1.5 / 3, 0.9 / 2
    assert torch.allclose(term.v0, torch.full_like(term.v0, lat.r * dy * dz / 6))


def test_hexagonal_counts():
    for rings in (1, 2, 3, 4):
        lat = tb.HexagonalLattice(rings, 4, 2.0, spacing=0.5)
        F = 1 + 3 * rings * (rings + 1)
        assert lat.num_filaments == F
        assert lat.boundary.sum() == 6 * rings
        assert lat.cells.shape == (6 * rings ** 2, 3)
        # Euler: V - E + T = 1 for a triangulated disc
        assert F - lat.pairs.shape[0] + lat.cells.shape[0] == 1


def test_triangulated_orientation_and_hull():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(20, 2))
    lat = tb.TriangulatedLattice(pts, 4, 2.0)
    p = pts[lat.cells.numpy()]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    assert (cross > 0).all()
    assert torch.equal(lat.stiff, lat.boundary)
    assert torch.allclose(lat.axis, torch.as_tensor(pts.mean(0)))


# Bad-input tests (sizes, coefficients, assembly, states, solver arguments) live in tests/test_bad_input.py.
