"""Known answers for the calibration's shape measures (measures.py)."""
import math
import sys
from pathlib import Path

import pytest
import torch

import torchbundle as tb

sys.path.insert(0, str(Path(__file__).resolve().parent))
import measures  # noqa: E402

F64 = torch.float64


def axi(n=4, length=2.0):
    return tb.AxisymmetricLattice(3, 6, n, length).to(F64)


def ref_nodes(lat):
    return lat.reference_positions()[None].to(F64)  # (1, F, n+1, 3)


def transform_yz(x, lat, fn):
    """Apply fn to the (y, z) of every node k >= 1 relative to the axis."""
    y = x.clone()
    p = y[..., 1:, 1:] - lat.axis
    y[..., 1:, 1:] = fn(p) + lat.axis
    return y


@pytest.mark.parametrize("lat", [axi(), tb.CartesianLattice(4, 4, 4, 2.0).to(F64)], ids=["axi", "cart"])
def test_reference_state_measures_nothing(lat):
    row = measures.summary(ref_nodes(lat), lat)[0]
    for key in ("end_shortening", "pinch_depth", "boundary_outward", "interior_deflection", "end_rotation",
                "end_spring_stretch"):
        assert abs(row[key]) < 1e-12, key
    assert row["end_spread"] == pytest.approx(1.0)
    assert row["breakthrough"] is False
    assert measures.label(row, lat.kind) == "unbuckled"


def test_rigid_rotation_of_the_cross_sections():
    lat = axi()
    psi = 0.3
    c, s = math.cos(psi), math.sin(psi)
    x = transform_yz(ref_nodes(lat), lat, lambda p: torch.stack((c * p[..., 0] - s * p[..., 1],
                                                                 s * p[..., 0] + c * p[..., 1]), -1))
    row = measures.summary(x, lat)[0]
    assert row["end_rotation"] == pytest.approx(psi, abs=1e-12)
    assert row["end_spread"] == pytest.approx(1.0, abs=1e-12)
    assert abs(row["pinch_depth"]) < 1e-12
    R = 1.0
    # Tangential displacement of ring i (radius i/3): R_i sin(psi); radial: R_i (cos(psi) - 1).
    for i, (t, r) in enumerate(zip(row["ring_tangential_mean"], row["ring_radial_mean"])):
        Ri = (i + 1) / 3
        assert t == pytest.approx(Ri * s / R, abs=1e-5)
        assert r == pytest.approx(Ri * (c - 1) / R, abs=1e-5)


def test_uniform_contraction_and_expansion():
    lat = axi()
    x = transform_yz(ref_nodes(lat), lat, lambda p: 0.8 * p)
    row = measures.summary(x, lat)[0]
    assert row["pinch_depth"] == pytest.approx(0.2, abs=1e-12)
    assert row["breakthrough"] is False
    x = transform_yz(ref_nodes(lat), lat, lambda p: 1.1 * p)
    row = measures.summary(x, lat)[0]
    assert row["breakthrough"] is True  # every filament of every line j is outside its ring
    assert row["boundary_outward"] == pytest.approx(0.1, abs=1e-12)
    assert row["end_spread"] == pytest.approx(1.1, abs=1e-12)


def test_breakthrough_needs_a_whole_line():
    """Thesis 8.2.2: one angular index j whose filaments all moved out."""
    lat = axi()
    x = ref_nodes(lat).clone()
    j = 2
    line = [i * lat.m + j for i in range(lat.l)]
    p = x[0, line, 1:, 1:] - lat.axis
    x[0, line, 1:, 1:] = 1.05 * p + lat.axis
    assert bool(measures.breakthrough(x, lat)[0])
    x[0, line[0], 1:, 1:] = lat.base[line[0], 1:]  # the innermost filament stays put
    assert not bool(measures.breakthrough(x, lat)[0])


def test_end_shortening_of_a_folded_chain():
    lat = axi(n=4, length=2.0)
    x = ref_nodes(lat).clone()
    x[..., -1, 0] = 0.5  # every end node moved from x = 2 to x = 0.5
    assert float(measures.end_shortening(x, lat)[0]) == pytest.approx(0.75)
    row = measures.summary(x, lat)[0]
    assert measures.label(row, lat.kind) == "collapsed"
