"""The catalogue of bad input: each gets an error that says what is wrong
and how to fix it, and nothing already written is damaged (issue 6).

Sections: lattice sizes and points; coefficients (loads, stiffnesses);
model assembly (a term on a lattice that cannot host it); states ``q``;
solver arguments; command-line overrides and configs; result files.

Covered elsewhere, on purpose not repeated here: the CLI's own key checks
(``tests/test_cli.py::test_bad_values_raise_naming_the_key``,
``test_bad_overrides_fail_at_compose``), every layout detail of
``result.npz`` (``tests/test_io.py``: truncated, newer, foreign files,
atomic writes) and a resume over a damaged result
(``tests/test_stability.py::test_resume_redoes_a_scene_whose_result_is_damaged``).
"""
import math
import re

import numpy as np
import pytest
import torch

import torchbundle as tb

F64 = torch.float64


def full_model(lat):
    load = tb.PinchLoad(0.1, 0.1) if lat.kind == "cartesian" else tb.RadialPinchLoad(0.1)
    return tb.Model(lat, [tb.Bending(1, 10), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.3), load,
                          tb.RotationLoad(0.01)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])


# -- lattices: sizes and points -------------------------------------------------
@pytest.mark.parametrize("args, match", [
    (dict(l=0, m=3, n=4), "l must be >= 1, got 0"),
    (dict(l=-2, m=3, n=4), "l must be >= 1, got -2"),
    (dict(l=2, m=-1, n=4), "m must be >= 1, got -1"),
    (dict(l=2, m=0, n=4), "m must be >= 1, got 0"),
    (dict(l=2, m=3, n=1), "n must be >= 2, got 1. A filament needs at least 2 edges"),
    (dict(l=2, m=3, n=0), "n must be >= 2, got 0"),
    (dict(l=2.5, m=3, n=4), "l must be an integer, got 2.5"),
    (dict(l=2, m=3, n="4"), "n must be an integer, got '4'"),
    (dict(l=True, m=3, n=4), "l must be an integer"),
])
def test_cartesian_bad_sizes(args, match):
    with pytest.raises((ValueError, TypeError), match=match):
        tb.CartesianLattice(args["l"], args["m"], args["n"], 1.0)


@pytest.mark.parametrize("make, match", [
    (lambda: tb.AxisymmetricLattice(2, 2, 4, 1.0), r"m must be >= 3, got 2. An axisymmetric ring needs at least 3"),
    (lambda: tb.AxisymmetricLattice(2, 1, 4, 1.0), "m must be >= 3, got 1"),
    (lambda: tb.AxisymmetricLattice(0, 4, 4, 1.0), "l must be >= 1, got 0"),
    (lambda: tb.AxisymmetricLattice(2, 4, 1, 1.0), "n must be >= 2, got 1"),
    (lambda: tb.AxisymmetricLattice(2, 3, 4, 1.0, radius=float("nan")), "radius must be finite and > 0"),
    (lambda: tb.AxisymmetricLattice(2, 3, 4, 1.0, radius=-1.0), "radius must be finite and > 0, got -1.0"),
    (lambda: tb.CartesianLattice(2, 2, 4, -1.0), "length must be finite and > 0, got -1.0"),
    (lambda: tb.CartesianLattice(2, 2, 4, 0.0), "length must be finite and > 0, got 0.0"),
    (lambda: tb.CartesianLattice(2, 2, 4, float("inf")), "length must be finite and > 0, got inf"),
    (lambda: tb.CartesianLattice(2, 2, 4, "long"), "length must be a real number"),
    (lambda: tb.CartesianLattice(2, 2, 4, 1.0, width=0.0), "width must be finite and > 0"),
    (lambda: tb.CartesianLattice(2, 2, 4, 1.0, height=-0.5), "height must be finite and > 0"),
    (lambda: tb.HexagonalLattice(0, 4, 1.0), "rings must be >= 1, got 0"),
    (lambda: tb.HexagonalLattice(1, 4, 1.0, spacing=0.0), "spacing must be finite and > 0"),
    (lambda: tb.HexagonalLattice(1, 1, 1.0), "n must be >= 2, got 1"),
])
def test_bad_lattice_arguments(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()


@pytest.mark.parametrize("points, kw, match", [
    (np.zeros((4, 3)), {}, r"points must have shape \(F, 2\) of \(y, z\), got \(4, 3\)"),
    (np.zeros(6), {}, "points must have shape"),
    (np.array([[0, 0], [1, 0.0]]), {}, "needs at least 3 filaments, got 2"),
    (np.array([[0, 0], [1, 0], [0, 1], [0, 0.0]]), {}, "two filaments share the same"),
    (np.array([[0, 0], [1, 0], [2, 0.0]]), {}, "cannot be triangulated \\(collinear or degenerate\\): all 3 "
                                               "filaments lie on one line"),
    (np.array([[0, 0], [1, 0], [0, 1], [1e-4, 1.0]]), {}, r"filaments 2 and 3 \(counting from 0\), at \(y, z\) = "
     r"\(0, 1\) and \(0\.0001, 1\), are 0\.0001 apart, less than 0\.001 of the median neighbour spacing 1"),
    (np.array([[0, 0], [1, 0], [0, np.nan]]), {}, "points must be finite"),
    (np.array([[0, 0], [1, 0], [0, 1.0]]), dict(stiff=[True, False]), r"stiff must be a boolean mask of shape \(3,\)"),
])
def test_bad_triangulated_points(points, kw, match):
    with pytest.raises(ValueError, match=match):
        tb.TriangulatedLattice(points, 4, 1.0, **kw)


# -- coefficients -----------------------------------------------------------------
@pytest.mark.parametrize("make, match", [
    (lambda: tb.Bending(-1.0, 1.0), r"b_int must be >= 0 \(a stiffness or penalty\), got -1.0"),
    (lambda: tb.Bending(1.0, -1e-9), "b_ext must be >= 0"),
    (lambda: tb.Springs(float("nan")), "k must be finite, got nan: a NaN or inf coefficient makes every energy NaN"),
    (lambda: tb.Springs(1.0, k_diag=-1.0), "k_diag must be >= 0"),
    (lambda: tb.NonOverlap(1.0, -2.0), "c2 must be >= 0"),
    (lambda: tb.NonOverlap(1.0, 1.0, signed="yes"), "signed must be True or False"),
    (lambda: tb.Pinned(-1.0), "c3 must be >= 0"),
    (lambda: tb.Pinned(1.0, twist=float("inf")), "twist must be finite"),
    (lambda: tb.Clamped(float("nan")), "c3 must be finite"),
    (lambda: tb.AxialLoad(float("inf")), r"force \(N_x\) must be finite, got inf"),
    (lambda: tb.AxialLoad(float("-inf")), r"force \(N_x\) must be finite"),
    (lambda: tb.AxialLoad(float("nan")), r"force \(N_x\) must be finite, got nan"),
    (lambda: tb.PinchLoad(0.1, float("nan")), r"force_z \(N_z\) must be finite"),
    (lambda: tb.RadialPinchLoad(float("nan")), r"force \(N_p\) must be finite"),
    (lambda: tb.RotationLoad(float("inf")), r"force \(N_rot\) must be finite"),
    (lambda: tb.RotationLoad("big"), "must be a number or a tensor, got 'big'"),
    (lambda: tb.AxialLoad(True), "must be a number or a tensor, got True"),
    (lambda: tb.AxialLoad(torch.zeros(2, 2)), "scalar or a 1-D tensor of one value per scene, got shape \\(2, 2\\)"),
    (lambda: tb.AxialLoad(torch.tensor([0.1, math.nan, 0.3])), r"force \(N_x\) must be finite"),
    (lambda: tb.Bending(torch.tensor([1.0, -1.0]), 1.0), "b_int must be >= 0"),
    (lambda: tb.AxialLoad(torch.tensor([1 + 1j])), "must be a real tensor"),
])
def test_bad_coefficients(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()


# -- model assembly: a term on a lattice that cannot host it ------------------------
@pytest.mark.parametrize("make, match", [
    (lambda lat: tb.Model(lat, [tb.PinchLoad(0.1, 0.1)]),
     "PinchLoad cannot be used on a axisymmetric lattice; it supports: cartesian"),
    (lambda lat: tb.Model(tb.HexagonalLattice(1, 4, 1.0), [tb.PinchLoad(0.1, 0.1)]),
     "PinchLoad cannot be used on a triangulated lattice"),
    (lambda lat: tb.Model(tb.CartesianLattice(2, 2, 4, 1.0), [tb.RadialPinchLoad(0.1)]),
     "RadialPinchLoad cannot be used on a cartesian lattice; it supports: axisymmetric, triangulated"),
    (lambda lat: tb.Model(lat, [tb.AxialLoad(0.1), tb.AxialLoad(0.2)]), r"duplicates \['axial'\]"),
    (lambda lat: tb.Model(lat, [], boundary=tb.ClampedJoint()), "ClampedJoint needs a Bending term in the model"),
    (lambda lat: tb.Model(lat, [tb.Pinned(1.0)], boundary=tb.AxialLoad(1.0)),
     r"boundary must hold boundary conditions \(Pinned, Clamped, ClampedJoint\), got AxialLoad"),
    (lambda lat: tb.Model(lat, ["bending"]), "terms and boundary must be EnergyTerm objects, got str"),
    (lambda lat: tb.Model("lattice", []), "lattice must be a torchbundle Lattice, got str"),
])
def test_bad_model_assembly(make, match):
    lat = tb.AxisymmetricLattice(2, 3, 4, 1.0)
    with pytest.raises((ValueError, TypeError), match=match):
        make(lat)


def test_mismatched_batch_sizes():
    lat = tb.CartesianLattice(1, 1, 4, 1.0)
    with pytest.raises(ValueError, match=r"different batch sizes \[2, 3\] \(\{'bending.b_int': 2, "
                                         r"'axial.force \(N_x\)': 3\}\); every per-scene coefficient tensor"):
        tb.Model(lat, [tb.Bending(torch.ones(2), 1.0), tb.AxialLoad(torch.ones(3))])
    ok = tb.Model(lat, [tb.Bending(1.0, 1.0), tb.AxialLoad(torch.tensor([0.1, 0.2, 0.3], dtype=F64))])
    with pytest.raises(ValueError, match=r"q0 has 2 scenes but the coefficients have 3; give q0 of shape \(3, 2, F, n\)"):
        tb.minimize(ok, ok.initial_state([0, 1]))


# -- states ---------------------------------------------------------------------------
def test_bad_states():
    model = full_model(tb.CartesianLattice(2, 3, 4, 1.0))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 2, 6, 4\) .* make one with model.initial_state"):
        model.energy(torch.zeros(2, 6, 5, dtype=F64))
    with pytest.raises(ValueError, match=r"q must have shape"):
        model.energy(torch.zeros(6, 4, dtype=F64))
    with pytest.raises(TypeError, match=r"q has dtype torch.float32 but the model is torch.float64; convert one"):
        model.energy(torch.zeros(2, 6, 4))
    with pytest.raises(TypeError, match="q must be a floating-point tensor, got dtype torch.int64"):
        model.energy(torch.zeros(2, 6, 4, dtype=torch.int64))
    with pytest.raises(TypeError, match="q must be a torch.Tensor"):
        model.energy([[0.0]])
    with pytest.raises(ValueError, match=r"q0 must be \(2, F, n\) or \(S, 2, F, n\)"):
        tb.minimize(model, torch.zeros(1, 1, 2, 6, 4, dtype=F64))
    with pytest.raises(TypeError, match="q has dtype torch.float32"):
        tb.minimize(model, torch.zeros(2, 6, 4))


def test_nan_state_is_refused_and_nothing_is_lost():
    model = full_model(tb.CartesianLattice(2, 2, 4, 1.0))
    q0 = model.initial_state(0)
    q0[0, 1, 2] = math.nan
    for method in ("lbfgs", "scipy", "batched"):
        with pytest.raises(tb.NonFiniteError, match=r"(not finite|non-finite energy or gradient) at the initial state.*check the loads and") as info:
            tb.minimize(model, q0, method=method)
        kept = info.value.result.q.reshape(q0.shape)
        assert torch.equal(torch.isnan(kept), torch.isnan(q0)) and torch.equal(kept.nan_to_num(), q0.nan_to_num())


@pytest.mark.parametrize("seed, err, match", [
    (None, ValueError, "seed is required: initial states are never unseeded"),
    ("0", TypeError, "seed must be an int or a sequence of ints, got '0'"),
    (1.5, TypeError, "seed must be an int"),
])
def test_bad_seeds(seed, err, match):
    model = full_model(tb.CartesianLattice(2, 2, 4, 1.0))
    with pytest.raises(err, match=match):
        model.initial_state(seed)


# -- solver arguments --------------------------------------------------------------------
@pytest.mark.parametrize("kw, err, match", [
    (dict(method="bfgs"), ValueError, r"method must be one of \('auto', 'newton', 'lbfgs', 'scipy', 'batched', 'newton_krylov'\), got 'bfgs'"),
    (dict(gtol=-1.0), ValueError, "gtol must be a positive number, got -1.0"),
    (dict(gtol=float("nan")), ValueError, "gtol must be a positive number"),
    (dict(max_iter=0), ValueError, "max_iter must be a positive integer, got 0"),
    (dict(max_iter=10.5), ValueError, "max_iter must be a positive integer"),
    (dict(time_limit=0), ValueError, "time_limit must be positive seconds or None, got 0"),
    (dict(time_limit=float("nan")), ValueError, "time_limit must be positive seconds"),
    (dict(time_limit="5"), TypeError, "time_limit must be a number of seconds or None, got '5'"),
    (dict(history_size=0), ValueError, r"history_size must be a positive integer \(the L-BFGS memory"),
    (dict(history_size=2.5), ValueError, "history_size must be a positive integer"),
    (dict(on_nonfinite="ignore"), ValueError, "on_nonfinite must be 'raise' or 'return', got 'ignore'"),
    (dict(callback="print"), TypeError, "callback must be callable"),
    (dict(coordinates="knots"), ValueError, r"coordinates must be one of \('edges', 'joints'\), got 'knots'"),
])
def test_bad_solver_arguments(kw, err, match):
    lat = tb.CartesianLattice(1, 1, 8, 1.0)
    model = tb.Model(lat, [tb.Bending(1.0, 1.0), tb.AxialLoad(1.0)], boundary=tb.Pinned(10.0))
    for method in ("lbfgs", "scipy", "batched") if "method" not in kw else (kw.pop("method"),):
        with pytest.raises(err, match=match):
            tb.minimize(model, model.initial_state(0), method=method, **kw)


@pytest.mark.parametrize("method", ["lbfgs", "batched"])
def test_joint_coordinates_only_with_scipy(method):
    model = tb.Model(tb.CartesianLattice(1, 1, 8, 1.0), [tb.Bending(1.0, 1.0)], boundary=tb.Pinned(10.0))
    with pytest.raises(ValueError, match=f"coordinates='joints' is supported by method='scipy' only, "
                                         f"got method='{method}'"):
        tb.minimize(model, model.initial_state(0), method=method, coordinates="joints")


def test_bad_solver_model():
    with pytest.raises(TypeError, match="model must be a torchbundle Model, got str"):
        tb.minimize("model", torch.zeros(2, 1, 4, dtype=F64))


# -- the command line ---------------------------------------------------------------------
def make_cfg(*overrides):
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


@pytest.mark.parametrize("override, match", [
    ("loads.nx=abc", "Value 'abc' of type 'str' could not be converted to Float\n    full_key: loads.nx"),
    ("lattice.n=2.5", "Value '2.5' of type 'float' could not be converted to Integer\n    full_key: lattice.n"),
    ("solver.method=bfgs", "Invalid value 'bfgs', expected one of [auto, newton, lbfgs, scipy, batched, newton_krylov]"),
    ("solver.coordinates=knots", "Invalid value 'knots', expected one of [edges, joints]"),
    ("render.field=curv", "Invalid value 'curv', expected one of [curvature, displacement, radial_displacement, x]"),
    ("seed=abc", "could not be converted to Integer\n    full_key: seed"),
    ("loads.nxx=1", "Key 'nxx' not in 'LoadsConfig'\n    full_key: loads.nxx"),
    ("nonsense=1", "Key 'nonsense' not in 'Config'"),
])
def test_bad_override_type_or_unknown_key(override, match):
    """The schema stops a wrong type or a misspelt key at compose time, naming
    the key. (Hydra's first line says which override; the cause says why.)"""
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException) as info:
        make_cfg(override)
    assert override.split("=")[0] in str(info.value)
    assert match in str(info.value.__cause__)
    if "not in" in match:
        assert "To append to your config use +" in str(info.value)
    elif "Invalid value" in match:
        assert info.value.__cause__.full_key == override.split("=")[0]


@pytest.mark.parametrize("overrides, err, match", [
    (["lattice.l=0"], ValueError, "l must be >= 1, got 0"),
    (["lattice.l=-3"], ValueError, "l must be >= 1, got -3"),
    (["lattice.n=1"], ValueError, "n must be >= 2, got 1. A filament needs at least 2 edges"),
    (["lattice.m=2"], ValueError, "m must be >= 3, got 2. An axisymmetric ring needs at least 3 filaments"),
    (["lattice=cartesian", "loads.np=0", "lattice.m=0"], ValueError, "m must be >= 1, got 0"),
    (["lattice.length=-2"], ValueError, "length must be finite and > 0, got -2.0"),
    (["loads.nx=nan"], ValueError, r"force \(N_x\) must be finite, got nan"),
    (["loads.nx=inf"], ValueError, r"force \(N_x\) must be finite, got inf"),
    (["loads.np=-inf"], ValueError, r"force \(N_p\) must be finite"),
    (["material.k=-1"], ValueError, r"k must be >= 0 \(a stiffness or penalty\)"),
    (["material.c2=nan"], ValueError, "c2 must be finite"),
    (["solver.gtol=-1"], ValueError, r"solver.gtol: must be a finite number > 0, got -1"),
    (["solver.max_iter=0"], ValueError, "solver.max_iter: must be an integer >= 1, got 0"),
    (["solver.time_limit=-5"], ValueError, "solver.time_limit: must be a finite number > 0 or null, got -5"),
    (["solver.history_size=0"], ValueError, "solver.history_size: must be an integer >= 1, got 0"),
    (["solver.coordinates=joints"], ValueError, r"solver.coordinates: joints is supported by solver.method=scipy"),
    (["resume=maybe"], ValueError, r"resume: must be true \(skip converged complete runs\), all"),
    (["lattice=cartesian"], ValueError, r"loads.np: radial_pinch acts on the axisymmetric or triangulated"),
])
def test_bad_config_values_fail_before_solving_and_write_nothing(overrides, err, match, tmp_path):
    """Values of the right type but outside their range stop the run before
    the solve, with the library's message, and write no file."""
    from torchbundle.app import cli

    out = tmp_path / "run"
    with pytest.raises(err, match=match):
        cli.run(make_cfg("render=off", *overrides), outdir=out)
    assert not out.exists() or list(out.iterdir()) == []


def test_bad_rerun_leaves_a_complete_run_intact(tmp_path):
    """A rerun with a bad value into a folder that holds a complete run fails
    without touching its files."""
    from torchbundle.app import cli

    tiny = ["lattice.l=1", "lattice.m=3", "lattice.n=4", "lattice.length=2", "loads.np=0", "solver.gtol=1e-3",
            "solver.time_limit=null", "render=off"]
    cli.run(make_cfg(*tiny, "loads.nx=0.01"), outdir=tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match="must be finite"):
        cli.run(make_cfg(*tiny, "loads.nx=nan", "resume=false"), outdir=tmp_path)
    with pytest.raises(ValueError, match="n must be >= 2"):
        cli.run(make_cfg(*tiny, "lattice.n=1", "resume=false"), outdir=tmp_path)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    assert after == before
    assert tb.load_result(tmp_path / "result.npz").q.shape == (2, 3, 4)


def test_bad_command_line_exits_nonzero_with_the_reason(tmp_path):
    """Through the real entry point: an unknown key fails with the key and
    the reason, in one line, exit status 2, and no run folder is made."""
    import os
    import subprocess
    import sys

    from pathlib import Path

    root = str(Path(__file__).resolve().parent.parent)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", HYDRA_FULL_ERROR="0", PYTHONPATH=root)
    p = subprocess.run([sys.executable, "-m", "torchbundle", "loads.nxx=0.1", f"hydra.run.dir={tmp_path / 'run'}"],
                       env=env, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.strip() == "torchbundle: error: loads.nxx: Key 'nxx' not in 'LoadsConfig'", p.stderr
    assert not (tmp_path / "run").exists() and list(tmp_path.iterdir()) == []


# -- result files ---------------------------------------------------------------------------
def test_result_files_that_cannot_be_read_say_what_to_do(tmp_path, monkeypatch):
    """tb.load_result on a truncated file and on one from a newer torchbundle:
    a ValueError naming the problem and the fix (details: tests/test_io.py)."""
    import torchbundle.io as tio

    lat = tb.CartesianLattice(1, 1, 4, 1.0)
    model = tb.Model(lat, [tb.Bending(1.0, 1.0)])
    res = tb.minimize(model, model.initial_state(0))
    path = tio.save_solve(tmp_path / "result.npz", model, res, "name: x\n")
    good = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match="is truncated or corrupt .* rerun the scene"):
        tb.load_result(tmp_path / "cut.npz")
    monkeypatch.setattr(tio, "_library_version", lambda: "99.0.0")
    tio.save_solve(tmp_path / "new.npz", model, res, "name: x\n")
    monkeypatch.undo()
    with pytest.raises(ValueError, match=r"newer than this torchbundle .* Upgrade torchbundle"):
        tb.load_result(tmp_path / "new.npz")
    with pytest.raises(FileNotFoundError, match="no result file at"):
        tb.load_result(tmp_path / "none.npz")
    assert path.read_bytes() == good  # reading never writes


# -- numbers: numpy scalars are numbers, bools are not, and amplitudes are finite -----------------
def test_initial_state_refuses_a_bad_amplitude_naming_it():
    model = tb.Model(tb.CartesianLattice(1, 2, 4, 1.0), [tb.Bending(1.0, 1.0)])
    for bad in (float("nan"), float("inf"), -float("inf"), -0.1, np.float32("nan")):
        with pytest.raises(ValueError, match=r"amplitude must be a finite number >= 0, got"):
            model.initial_state(0, amplitude=bad)
    for bad in ("0.1", None, True, np.bool_(False), torch.tensor(0.1), [0.1]):
        with pytest.raises(TypeError, match=r"amplitude must be a real number, got"):
            model.initial_state(0, amplitude=bad)
    with pytest.raises(ValueError, match="amplitude must be a finite number"):
        model.initial_state([0, 1], amplitude=float("nan"))
    assert torch.equal(model.initial_state(3, amplitude=0), model.reference_state())


def test_seeds_are_integers_python_or_numpy_but_not_bools():
    model = tb.Model(tb.CartesianLattice(1, 2, 4, 1.0), [tb.Bending(1.0, 1.0)])
    q = model.initial_state(5)
    assert torch.equal(model.initial_state(np.int64(5)), q) and torch.equal(model.initial_state(np.int32(5)), q)
    assert torch.equal(model.initial_state(np.array([5, 6]))[0], q)
    assert torch.equal(model.initial_state(torch.tensor([5, 6]))[0], q)
    for bad in (True, np.bool_(True), 1.5, np.float64(5.0), "5", [0, True], torch.tensor([1.0])):
        with pytest.raises(TypeError, match="seed must"):
            model.initial_state(bad)
    with pytest.raises(ValueError, match="seed: an empty sequence"):
        model.initial_state([])
    with pytest.raises(ValueError, match=r"seed must be in \[-2\*\*63, 2\*\*64\)"):
        model.initial_state(2 ** 64)


def test_numpy_scalars_are_accepted_wherever_python_numbers_are():
    lat = tb.CartesianLattice(np.int64(1), np.int32(2), np.int64(4), np.float32(2.0), width=np.float64(1.0),
                              height=np.float32(0.5))
    ref = tb.CartesianLattice(1, 2, 4, 2.0, width=1.0, height=0.5)
    assert torch.allclose(lat.base, ref.base)
    assert tb.AxisymmetricLattice(np.int64(1), np.int64(3), np.int64(4), np.float32(2.0)).num_filaments == 3
    terms = [tb.Bending(np.float32(1.0), np.float64(2.0)), tb.Springs(np.float32(1e-5)), tb.AxialLoad(np.int64(1))]
    model = tb.Model(lat, terms, boundary=tb.Pinned(np.float32(10.0), twist=np.float64(0.1)))
    plain = tb.Model(ref, [tb.Bending(1.0, 2.0), tb.Springs(float(np.float32(1e-5))), tb.AxialLoad(1)],
                     boundary=tb.Pinned(10.0, twist=0.1))
    q = model.initial_state(np.int64(2), amplitude=np.float32(0.25))
    assert model.energy(q).item() == pytest.approx(plain.energy(plain.initial_state(2, 0.25)).item(), rel=1e-12)
    assert tb.Containment(1.0, margin=np.float32(0.0)).margin == 0.0


class _Built(Exception):
    """Raised by a ``build`` callback: the arguments before it were accepted."""


def _build(load):
    raise _Built(load)


def _numeric_arguments():
    """Every numeric argument outside the lattices and terms (issue 16 item 11):
    ``name -> call(value)``. Each call either returns, or raises ``_Built``
    once its checks are passed (``build`` is called only after them)."""
    from torchbundle import implicit, stability, twist
    from torchbundle.analysis import Thresholds
    from torchbundle.continuation import seed_consistency
    from torchbundle.solvers.batched import batched_lbfgs

    column = tb.Model(tb.CartesianLattice(1, 1, 4, 1.0), [tb.Bending(1.0, 1.0), tb.AxialLoad(1.0)], [tb.Pinned(1e3)])
    q = column.reference_state()
    target = torch.zeros(3)
    return {
        "k": lambda v: stability.lowest_eigenvalues(column, q, k=v),
        "tol": lambda v: stability.lowest_eigenvalues(column, q, tol=v),
        "lo": lambda v: stability.critical_load(_build, v, 20.0),
        "hi": lambda v: stability.critical_load(_build, -1.0, v),
        "rtol": lambda v: stability.critical_load(_build, 1.0, 20.0, rtol=v),
        "loads[0]": lambda v: tb.continuation(_build, [v], q),
        "eigs": lambda v: tb.continuation(_build, [1.0], q, eigs=v),
        "jump": lambda v: tb.continuation(_build, [1.0], q, jump=v),
        "hysteresis_tol": lambda v: tb.continuation(_build, [1.0], q, hysteresis_tol=v),
        "level": lambda v: seed_consistency(_build, [1.0], [0], level=v),
        "seeds[0]": lambda v: seed_consistency(_build, [1.0], [v]),
        "thresholds: buckle": lambda v: Thresholds(buckle=v),
        "max_dense": lambda v: implicit.HessianSolver(column, q, max_dense=v),
        "eig_rtol": lambda v: implicit.HessianSolver(column, q, eig_rtol=v),
        "cg_maxiter": lambda v: implicit.HessianSolver(column, q, cg_maxiter=v),
        "max_grad_rms": lambda v: implicit.attach(column, q, max_grad_rms=v),
        "steps": lambda v: implicit.refine(column, q, steps=v),
        "params0['b']": lambda v: tb.fit(_build, target, {"b": v}),
        "first_step": lambda v: tb.fit(_build, target, {"b": 0.01}, first_step=v),
        "residual_variance": lambda v: tb.fit(_build, target, {"b": 0.01}, residual_variance=v),
        "chunk": lambda v: batched_lbfgs(column, q[None], max_iter=1, chunk=v),
        "angle": lambda v: twist.set_twist(column, v),
        "angles[0]": lambda v: twist.sweep(column, [v], q, max_iter=1),
    }


INTEGER_ARGUMENTS = {"k", "eigs", "seeds[0]", "max_dense", "cg_maxiter", "steps", "chunk"}


@pytest.mark.parametrize("name", sorted(_numeric_arguments()))
def test_numpy_scalars_pass_and_bools_and_text_fail_in_every_numeric_argument(name):
    """np.float32(1e-5) and np.int64(5) were refused by stability, continuation,
    classify, implicit, fit and twist ("not a positive number"), and True
    taken as 1 (issue 16 item 11): each is checked by torchbundle._checks now."""
    call = _numeric_arguments()[name]
    good = {"k": 1, "eigs": 1, "seeds[0]": 0, "max_dense": 100, "cg_maxiter": 10, "steps": 0, "chunk": 0}.get(name)
    if name in INTEGER_ARGUMENTS:
        values = [np.int64(good), np.int32(good)]
    else:
        good = 1e-10 if name == "eig_rtol" else 0.5
        values = [np.float32(good), np.float64(good)]
    for value in values:
        try:
            call(value)
        except _Built:
            pass
        except ValueError as exc:
            if name != "angle":  # a twist needs a Pinned end: the ValueError says so, after the angle's check
                raise
            assert "no Pinned condition" in str(exc)
    for bad in (True, np.bool_(False), "0.5"):
        with pytest.raises(TypeError, match=re.escape(name) + " must be"):
            call(bad)


def test_bools_are_refused_where_numbers_are_expected():
    cases = {
        "l must be an integer": lambda: tb.CartesianLattice(np.bool_(True), 2, 4, 1.0),
        "n must be an integer": lambda: tb.CartesianLattice(1, 2, True, 1.0),
        "length must be a real number": lambda: tb.CartesianLattice(1, 2, 4, np.bool_(True)),
        "b_int must be a number or a tensor": lambda: tb.Bending(np.bool_(True)),
        "k must be a real number or array, got an array of dtype bool": lambda: tb.Springs(np.array([True])),
        "margin must be a real number": lambda: tb.Containment(1.0, margin=True),
    }
    for message, make in cases.items():
        with pytest.raises(TypeError, match=message):
            make()


def test_energy_and_grad_checks_q_before_touching_it():
    """Found by tests/test_properties.py: a list gave AttributeError ('detach')
    and an integer tensor a RuntimeError from requires_grad_."""
    model = tb.Model(tb.CartesianLattice(1, 2, 4, 1.0), [tb.Bending(1.0, 1.0)])
    q = model.initial_state(0)
    with pytest.raises(TypeError, match=r"q must be a torch.Tensor"):
        model.energy_and_grad(q.tolist())
    with pytest.raises(TypeError, match=r"q must be a floating-point tensor, got dtype torch.int64"):
        model.energy_and_grad(q.to(torch.int64))
