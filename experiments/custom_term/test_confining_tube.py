"""The user-written ConfiningTube, checked by tb.testing in three lines, plus
one check of its physics against a hand calculation."""
import math

import pytest
import torch

import torchbundle as tb
from confining_tube import ConfiningTube


def test_confining_tube_with_tb_testing():
    tb.testing.assert_gradients(ConfiningTube(2.0, clearance=0.02))
    tb.testing.assert_reference_stationary(ConfiningTube(2.0))
    tb.testing.assert_batched_equals_loop(ConfiningTube(2.0, clearance=0.02))


def test_random_states_touch_the_wall(bundle_lattice, bundle_random_state):
    """So that the gradient check above exercises the wall, not a zero."""
    model = tb.Model(bundle_lattice, [ConfiningTube(2.0, clearance=0.02)])
    assert model.energy(bundle_random_state(model, 0)).item() > 0


def test_tilted_filament_against_hand_calculation():
    """One filament at the axis, tilted rigidly by θ0 in the x-y plane: node k
    is at ρ = k r sin θ0, so E = c Σ_k max(0, k r sin θ0 − R)²."""
    n, L, R, c, th0 = 8, 4.0, 0.7, 3.0, 0.4
    model = tb.Model(tb.CartesianLattice(1, 1, n, L), [ConfiningTube(c, radius=R)])
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0] = th0
    r = L / n
    expected = c * sum(max(0.0, k * r * math.sin(th0) - R) ** 2 for k in range(1, n + 1))
    assert expected > 0
    assert model.energy(q).item() == pytest.approx(expected, rel=1e-12)


def test_bad_radius():
    with pytest.raises(ValueError, match="radius must be a positive number"):
        ConfiningTube(1.0, radius=-1.0)
    with pytest.raises(ValueError, match="radius=0.5 is inside the bundle"):
        tb.Model(tb.AxisymmetricLattice(2, 4, 3, 1.0), [ConfiningTube(1.0, radius=0.5)])
