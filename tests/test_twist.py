"""Torsion by displacement: the pinned energy at twist 0 is the thesis's 5.35,
autograd's torque equals a finite difference of the equilibrium energy, and
the sweep job runs from its config."""
import math

import numpy as np
import pytest
import torch

import reference as ref
import torchbundle as tb
from torchbundle import twist as tw


def thesis_pinned(x, base, c3):
    """Thesis (5.35): C3 Σ_f (y[f,n] - y[f,0])² + (z[f,n] - z[f,0])²."""
    return c3 * sum((x[f, -1, 1] - base[f, 1]) ** 2 + (x[f, -1, 2] - base[f, 2]) ** 2 for f in range(len(base)))


@pytest.mark.parametrize("lat", [tb.AxisymmetricLattice(3, 5, 4, 2.0), tb.CartesianLattice(3, 2, 4, 2.0),
                                 tb.HexagonalLattice(1, 4, 2.0)], ids=lambda lat: lat.kind)
def test_zero_twist_is_the_thesis_pinned_energy(lat):
    for twist in (0.0, 2 * math.pi):
        model = tb.Model(lat, [], boundary=tb.Pinned(7.0, twist=twist))
        q = tb.testing.random_state(model, 3, scale=0.4)
        x = ref.nodes(q.numpy(), lat.base.numpy(), lat.n, lat.length)
        assert model.energy(q).item() == pytest.approx(thesis_pinned(x, lat.base.numpy(), 7.0), rel=1e-12)


def test_twisted_end_target_is_the_rotated_cross_section():
    """With every filament straight, the end nodes sit at the base points, so
    E = C3 Σ |P - R(τ)P|² = C3 Σ 2|P|²(1 - cos τ), and ∂E/∂τ = C3 Σ 2|P|² sin τ."""
    lat = tb.AxisymmetricLattice(2, 6, 3, 1.0)
    model = tb.Model(lat, [], boundary=tb.Pinned(5.0, twist=0.7))
    q = model.reference_state()
    P2 = float((lat.base[:, 1:] ** 2).sum())
    assert model.energy(q).item() == pytest.approx(5.0 * 2 * P2 * (1 - math.cos(0.7)), rel=1e-13)
    assert tw.torque(model, q).item() == pytest.approx(5.0 * 2 * P2 * math.sin(0.7), rel=1e-13)


def small_model():
    lat = tb.AxisymmetricLattice(2, 6, 8, 3.0)
    return tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.05), tb.NonOverlap(1e-3, 1.0)],
                    boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])


def test_autograd_torque_equals_finite_difference_of_equilibrium_energy():
    """T = dE*/dτ: autograd's ∂E/∂τ at the minimum q*(τ) against the central
    difference (E*(τ+h) - E*(τ-h)) / 2h of minimised energies."""
    model = small_model()
    tau, h = 0.4, 1e-3
    data = tw.sweep(model, [tau], model.initial_state(0), method="scipy", gtol=1e-7, max_iter=5000)
    assert data["converged"][0]
    q_star = torch.as_tensor(data["q"][0])
    e_pm = []
    for a in (tau + h, tau - h):
        tw.set_twist(model, a)
        res = tb.minimize(model, q_star, method="scipy", gtol=1e-7, max_iter=5000)
        assert res.grad_rms.item() < 1e-7
        e_pm.append(res.energy.item())
    fd = (e_pm[0] - e_pm[1]) / (2 * h)
    assert data["torque"][0] > 0  # it resists the twist
    assert data["torque"][0] == pytest.approx(fd, rel=1e-5)  # measured: 2.5e-8 apart


def test_sweep_is_a_continuation_with_a_linear_start():
    model = small_model()
    data = tw.sweep(model, [0.0, 0.05, 0.1], model.initial_state(0), method="scipy", gtol=1e-8)
    assert data["converged"].all()
    assert data["q"].shape == (3, *model.state_shape)
    assert abs(data["torque"][0]) < 1e-3 * data["torque"][1]  # untwisted: no torque (to the solve's accuracy)
    k1, k2 = data["torque"][1] / 0.05, data["torque"][2] / 0.1
    assert k1 > 0 and k2 == pytest.approx(k1, rel=2e-2)  # linear elasticity at small twist
    assert data["energy"][2] > data["energy"][1] > data["energy"][0]
    assert set(data["energies"]) >= {"bending", "springs", "pinned", "clamped"}
    # the end cross-section has turned through the prescribed twist (analysis.twist_profile, layer n),
    # short of it by the pinned penalty's compliance (C3 = 100): measured 0.0984
    x = model.positions(torch.as_tensor(data["q"][2]))
    assert tb.analysis.twist_profile(x, model.lattice)[-1].item() == pytest.approx(0.1, rel=3e-2)


def test_batched_torque_per_scene():
    model = tb.Model(tb.AxisymmetricLattice(2, 4, 3, 1.0), [tb.Springs(0.1)],
                     boundary=tb.Pinned(3.0, twist=torch.tensor([0.1, 0.3], dtype=torch.float64)))
    q = tb.testing.random_state(model, 0, batch=(2,))
    T = tw.torque(model, q)
    assert T.shape == (2,)
    for s in range(2):
        assert T[s].item() == pytest.approx(tw.torque(model.select(s), q[s]).item(), rel=1e-13)


def test_bad_input():
    model = tb.Model(tb.AxisymmetricLattice(2, 4, 3, 1.0), [tb.Springs(0.1)], boundary=tb.Clamped(1.0))
    with pytest.raises(ValueError, match="model has no Pinned condition"):
        tw.torque(model, model.reference_state())
    model = small_model()
    with pytest.raises(ValueError, match="angles must be a non-empty list of finite numbers"):
        tw.sweep(model, [], model.reference_state())
    with pytest.raises(ValueError, match=r"angles\[1\] must be finite, got nan"):
        tw.sweep(model, [0.0, float("nan")], model.reference_state())
    with pytest.raises(ValueError, match="angle must be a finite number"):
        tw.set_twist(model, float("inf"))


def test_twist_sweep_job_from_config(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[
            "experiment=twist/asm_twist_sweep", "lattice.l=2", "lattice.m=4", "lattice.n=4",
            "params.angles=[0.0,0.2,0.4]", "params.render_at=[0.4]", "render=off", f"outdir={tmp_path}"])
    assert cfg.job == "torchbundle.app.jobs.twist_sweep"
    summary = cli.run(cfg)
    assert summary["angles"] == [0.0, 0.2, 0.4] and len(summary["torque"]) == 3
    assert all(summary["converged"])
    assert (tmp_path / "torque.png").is_file() and (tmp_path / "twist_sweep.npz").is_file()
    data = np.load(tmp_path / "twist_sweep.npz")
    assert data["q"].shape == (3, 2, 8, 4) and np.allclose(data["torque"], summary["torque"])
    assert summary["torsional_stiffness"] == pytest.approx(summary["torque"][1] / 0.2)
