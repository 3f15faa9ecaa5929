"""Load paths (tb.continuation) and critical loads by seed consistency."""
import json
import math

import pytest
import torch

import torchbundle as tb
from torchbundle.continuation import seed_consistency

N = 24
PCR = math.pi ** 2  # pinned, B = L = 1


def column(P):
    return tb.Model(tb.CartesianLattice(1, 1, N, 1.0), [tb.Bending(1.0, 1.0), tb.AxialLoad(P)], [tb.Pinned(1e5)])


def test_single_filament_path_across_the_euler_load():
    loads = [PCR * f for f in (0.7, 0.9, 1.1, 1.3)]
    res = tb.continuation(column, loads, column(0.0).reference_state(), eigs=2, down=True)
    up = res.up
    assert [s.load for s in up] == loads and [s.load for s in res.down] == loads[-2::-1]
    short = res.series("end_shortening_mean")
    lam = res.series("lambda_min")
    # below: straight (λ_min > 0, shortening 0); above: bent, shortening > 0
    assert abs(short[0]) < 1e-9 and abs(short[1]) < 1e-9
    assert lam[0] > 0 and lam[1] > 0
    assert short[2] > 0.05 and short[3] > short[2]
    assert [s.label for s in up] == ["straight", "straight", "internal_buckling", "internal_buckling"]
    # the straight state's lowest eigenvalue crosses zero at P_cr: λ = λ0 - P r is linear in P
    r = 1.0 / N
    slope = (lam[1] - lam[0]) / (loads[1] - loads[0])
    assert slope == pytest.approx(-r, rel=1e-6)
    p_cross = loads[0] + lam[0] / r
    assert p_cross == pytest.approx(PCR, rel=2e-3)
    # the buckled states are stable (their rotation about the axis is a zero mode)
    assert all(s.eigenvalues[0] > -1e-6 for s in up[2:])
    assert up[2].retries >= 1  # the straight start had to escape along the buckling mode
    # elastica: end shortening ≈ 2 (P/P_cr - 1) near onset (pinned column)
    assert short[2] == pytest.approx(2 * (1.1 * PCR / tb.stability.critical_load(column, 5, 15) - 1), rel=0.15)
    # a supercritical bifurcation: no hysteresis between the up and down paths
    assert res.hysteresis == []
    assert res.jumps and res.jumps[0][:3] == ("up", loads[1], loads[2])
    json.dumps(res.to_dict())


def test_continuation_bad_inputs():
    q0 = column(0.0).reference_state()
    with pytest.raises(ValueError, match="strictly increasing"):
        tb.continuation(column, [2.0, 1.0], q0)
    with pytest.raises(ValueError, match="at least one load"):
        tb.continuation(column, [], q0)
    with pytest.raises(ValueError, match="eigs must be"):
        tb.continuation(column, [1.0], q0, eigs=-1)
    with pytest.raises(TypeError, match="q0 must be a torch.Tensor"):
        tb.continuation(column, [1.0], [0.0])
    with pytest.raises(TypeError, match="must return a torchbundle Model"):
        tb.continuation(lambda P: 3, [1.0], q0)
    with pytest.raises(ValueError, match="jump must be a positive number"):
        tb.continuation(column, [1.0], q0, jump=0)


def test_seed_consistency_on_a_column():
    # below P_cr every seed relaxes straight, above it every seed buckles
    res = seed_consistency(column, [0.8 * PCR, 1.2 * PCR], seeds=[0, 1, 2], label="internal_buckling", level=1.0)
    assert res.fractions == [0.0, 1.0] and res.critical == pytest.approx(1.2 * PCR)
    assert len(res.labels[0]) == 3
    # the same with one batch of loads x seeds and per-scene coefficients
    res2 = seed_consistency(column, [0.8 * PCR, 1.2 * PCR], seeds=[0, 1, 2], label="internal_buckling",
                            all_at_once=True)
    assert res2.fractions == [0.0, 1.0]
    json.dumps(res.to_dict())
    with pytest.raises(ValueError, match="label must be one of"):
        seed_consistency(column, [1.0], [0], label="snapped")
    with pytest.raises(ValueError, match="level must be a fraction"):
        seed_consistency(column, [1.0], [0], level=0)
    with pytest.raises(ValueError, match="seeds must hold"):
        seed_consistency(column, [1.0], [])
