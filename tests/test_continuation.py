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
    # The buckling plane is a zero mode (a turn about the axis): solves may turn it a little
    # between the up and down paths (1% of L measured with lbfgs, 10% with Newton's steps), which
    # the node-distance hysteresis test cannot tell from hysteresis; a snap would move it by O(L).
    res = tb.continuation(column, loads, column(0.0).reference_state(), eigs=2, down=True, method="lbfgs",
                          hysteresis_tol=0.05)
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
    assert all(s.status == "converged" for s in up[2:])  # certified: lowest eigenvalue > -1e-8 max|H_ii|
    assert up[2].retries >= 1  # the straight start had to escape along the buckling mode
    # the pinned elastica's end shortening at P/P_cr_n (measured: 3% at n = 24, falling as O(1/n²))
    from torchbundle.app.jobs import elastica_shortening

    pcr_n = tb.stability.critical_load(column, 5, 15)
    for s, v in zip(up[2:], short[2:]):
        assert v == pytest.approx(elastica_shortening(s.load / pcr_n), rel=0.05)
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


# -- the analysis jobs of conf/experiment/analysis, at tiny size ----------------
def _cfg(*overrides):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def test_euler_validation_job_tiny(tmp_path):
    from torchbundle.app import cli

    cfg = _cfg("experiment=analysis/euler_validation", f"outdir={tmp_path}", "params.ns=[8,16,32]",
               "params.c3_study=[1000.0,1.0e6]", "params.n_c3=16", "params.path_n=8",
               "params.path_fractions=[0.8,1.2]")
    s = cli.run(cfg)
    rec = json.loads((tmp_path / "euler_validation.json").read_text())
    assert abs(s["orders"]["pinned"] - 2) < 0.1 and abs(s["orders"]["clamp"] - 1) < 0.2
    assert rec["path"]["labels"] == ["straight", "internal_buckling"]
    for f in ("euler_convergence.png", "euler_load_response.png", "euler_eigenvalues.png"):
        assert (tmp_path / f).stat().st_size > 1000, f
    assert json.loads((tmp_path / "summary.json").read_text())["orders"] == s["orders"]


def test_breakthrough_and_phase_jobs_tiny(tmp_path):
    from torchbundle.app import cli

    small = ["lattice.l=2", "lattice.m=5", "lattice.length=4", "params.n=6", "params.max_iter=300",
             "params.time_limit=null", "material=thesis_per_node", "material.b_int=1.0", "material.b_ext=10.0", "material.k=0.01",
             "material.c1=1e-3", "material.c2=1.0", "material.c3=1000.0", "bc=clamped_clamped"]
    cfg = _cfg("experiment=analysis/breakthrough_np02", f"outdir={tmp_path / 'b'}", *small,
               "params.loads=[0.05,0.3]", "params.seeds=[0,1]", "params.animate=true")
    s = cli.run(cfg)
    assert len(s["fractions"]) == 2 and all(0 <= f <= 1 for f in s["fractions"])
    rec = json.loads((tmp_path / "b" / "breakthrough_np02.json").read_text())
    assert len(rec["path"]["labels"]) == 2
    assert (tmp_path / "b" / "breakthrough_path.gif").stat().st_size > 1000
    cfg = _cfg("experiment=analysis/phase_diagram_asm", f"outdir={tmp_path / 'p'}", *small,
               "params.nx=[0.0,0.3]", "params.np=[0.0,0.1]")
    s = cli.run(cfg)
    assert len(s["labels"]) == 2 and len(s["labels"][0]) == 2
    assert s["labels"][0][0] == "straight"  # no load at all
    assert (tmp_path / "p" / "phase_diagram_asm.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="params: unknown key"):
        cli.run(_cfg("experiment=analysis/phase_diagram_asm", f"outdir={tmp_path / 'x'}", "+params.bogus=1"))
