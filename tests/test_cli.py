"""The Hydra command line (torchbundle/app/: cli.py, config.py, collect.py; torchbundle/conf/)."""
import csv
import json
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import torchbundle as tb
from torchbundle.app import cli, collect
from torchbundle.app.config import SolverConfig

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "torchbundle" / "conf"
# A tiny scene: solves in well under a second.
TINY = ["lattice.l=2", "lattice.m=4", "lattice.n=6", "lattice.length=4", "loads.nx=0.01", "loads.np=0.0",
        "solver.gtol=1e-4", "solver.time_limit=null", "solver.max_iter=2000"]
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", HYDRA_FULL_ERROR="0")


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def python(*args, cwd=ROOT, timeout=300):
    return subprocess.run([sys.executable, *args], cwd=cwd, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


# -- composition --------------------------------------------------------------
def _experiments():
    return sorted(p.relative_to(CONF / "experiment").with_suffix("").as_posix()
                  for p in (CONF / "experiment").rglob("*.yaml"))


@pytest.fixture
def points_csv(tmp_path):
    from torchbundle.lattice import hexagonal_points

    p = tmp_path / "points.csv"
    pts = hexagonal_points(1, 0.5)
    p.write_text("y,z\n" + "\n".join(f"{float(y)!r},{float(z)!r}" for y, z in pts) + "\n")
    return p


def _options(group):
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


@pytest.mark.parametrize("lattice", _options("lattice"))
@pytest.mark.parametrize("bc", _options("bc"))
def test_every_group_option_composes_and_builds(lattice, bc, points_csv):
    extra = [f"lattice.points_file={points_csv}"] if lattice == "triangulated" else []
    loads = ["loads.np=0", "loads.ny=0.01"] if lattice == "cartesian" else []
    solvers, renders = _options("solver"), _options("render")
    for i in range(max(len(solvers), len(renders))):
        solver, render = solvers[i % len(solvers)], renders[i % len(renders)]
        cfg = make_cfg(f"lattice={lattice}", f"bc={bc}", f"solver={solver}", f"render={render}", "lattice.n=6",
                       *extra, *loads)
        assert cfg.bc.kind == bc and cfg.solver.method == solver
        assert cfg.render.enabled is (render == "on")
        model = cli.build_model(cfg)
        names = [t.name for t in model.terms]
        clamped = bc in ("clamped_clamped", "clamped_pinned", "clamped_free", "rotation")
        assert ("clamped_joint" in names) is clamped and "clamped" not in names  # bc.clamp=joint, the default
        assert ("pinned" in names) is (bc in ("clamped_clamped", "clamped_pinned", "pinned_pinned"))
        assert model.lattice.kind == {"hexagonal": "triangulated"}.get(lattice, lattice)


def test_the_experiment_configs_are_found():
    """The parametrised test below would silently run no case if the packaged configs moved."""
    assert len(_experiments()) >= 20, CONF / "experiment"


@pytest.mark.parametrize("experiment", _experiments())
def test_every_experiment_composes_and_builds(experiment, monkeypatch):
    # Experiments may place terms from their own folder (run with PYTHONPATH=experiments/<name>).
    for d in sorted((ROOT / "experiments").glob("*/")):
        monkeypatch.syspath_prepend(str(d))
    cfg = make_cfg(f"experiment={experiment}")
    model = cli.build_model(cfg)
    e = model.energy(model.initial_state(int(cfg.seed)))
    assert torch.isfinite(e).all()
    if cfg.job != "solve":
        from hydra.utils import get_method

        assert callable(get_method(cfg.job))


def test_defaults_and_schema():
    # The values live once, in the YAML files; the composed config carries them, typed.
    cfg = make_cfg()
    top = OmegaConf.load(CONF / "config.yaml")
    for group, option in (("lattice", "axisymmetric"), ("bc", "clamped_clamped"), ("solver", "auto"),
                          ("render", "on")):
        for k, v in OmegaConf.to_container(OmegaConf.load(CONF / group / f"{option}.yaml"), resolve=False).items():
            if k != "defaults":
                assert OmegaConf.to_container(cfg[group], resolve=False)[k] == v, (group, k)
    for k, v in OmegaConf.load(CONF / "material" / "per_length.yaml").items():
        assert cfg.material[k] == v, k
        assert isinstance(cfg.material[k], float) or k in ("scaling", "cut", "lattice_length"), k
    # the lattice's length is the material's calibrated one (tests/test_defaults.py checks every preset)
    assert cfg.lattice.length == cfg.material.lattice_length.axisymmetric == 1.15
    assert str(cfg.material.scaling.value) == "per_length" and str(cfg.material.cut.value) == "achiral"
    assert str(cfg.bc.clamp.value) == "joint"
    for k, v in OmegaConf.to_container(top.loads, resolve=False).items():
        if k != "np":
            assert cfg.loads[k] == v, k
    # the thesis's per-node N_p = 0.1, read at material.thesis_n nodes: 0.1 * 12 / L per unit length
    assert cfg.loads.np == pytest.approx(0.1 * cfg.material.thesis_n / cfg.lattice.length, rel=1e-15)
    assert make_cfg("material.scaling=thesis").loads.np == 0.1
    assert set(cfg.loads) == {"nx", "ny", "nz", "np", "nrot"}
    assert {"b_int", "b_ext", "k", "c1", "c2", "c3"} <= set(cfg.material)
    assert set(cfg.lattice) == {"_target_", "l", "m", "n", "length", "radius"}
    assert isinstance(cfg.lattice.n, int) and isinstance(cfg.lattice.length, float)
    assert cfg.seed == 0 and cfg.job == "solve" and cfg.params == {} and cfg.terms == []
    assert cfg.render.field == "curvature" and cfg.dtype == "float64" and cfg.threads == 1 and cfg.resume is True
    cart = make_cfg("lattice=cartesian")
    for k, v in OmegaConf.to_container(OmegaConf.load(CONF / "lattice" / "cartesian.yaml"), resolve=False).items():
        if k != "defaults":
            assert OmegaConf.to_container(cart.lattice, resolve=False)[k] == v, k
    assert cart.lattice.length == cart.material.lattice_length.cartesian == 1.9
    assert SolverConfig().time_limit is None and SolverConfig().gtol == 1e-5
    # The default solver is auto with no wall-clock limit.
    assert cfg.solver.method == "auto" and cfg.solver.time_limit is None


def test_one_source_of_defaults():
    """The term catalogue interpolates material.* and loads.*: a value set once
    reaches the built term, and no catalogue file holds its own number for a
    material or load symbol."""
    cfg = make_cfg("material.b_int=0.02", "loads.nx=0.3")
    m = cli.build_model(cfg)
    assert float(m.term("bending").b_int) == 0.02 and float(m.term("axial").force) == 0.3
    assert float(m.term("bending").b_ext) == cfg_value("material.b_ext")
    for f in (CONF / "term_catalogue").glob("*.yaml"):
        node = OmegaConf.to_container(OmegaConf.load(f), resolve=False)
        for k, v in node.items():
            if k in ("b_int", "b_ext", "k", "k_diag", "c1", "c2", "c3", "force", "force_y", "force_z"):
                assert isinstance(v, str) and v.startswith("${"), (f.name, k, v)


def test_terms_override_from_the_command_line(tmp_path):
    """terms= is a plain list (the catalogue group is term_catalogue), so an
    override replaces it."""
    cfg = make_cfg("terms=[{_target_: torchbundle.Containment, c: 5.0, margin: 0.0}]", "loads.np=0")
    m = cli.build_model(cfg)
    assert float(m.term("containment").c) == 5.0


def test_bad_overrides_fail_at_compose():
    with pytest.raises(ConfigCompositionException) as e:
        make_cfg("lattice.n=abc")
    assert "Value 'abc' of type 'str' could not be converted to Integer" in str(e.value.__cause__)
    with pytest.raises(ConfigCompositionException, match="Could not override 'lattice.nn'") as e:
        make_cfg("lattice.nn=3")
    assert "Key 'nn' not in 'AxisymmetricLatticeConfig'" in str(e.value.__cause__)
    with pytest.raises(ConfigCompositionException, match="Could not find 'lattice/hexagon'"):
        make_cfg("lattice=hexagon")


@pytest.mark.parametrize("override,message", [
    ("lattice.n=abc", "Value 'abc' of type 'str' could not be converted to Integer\n    full_key: lattice.n"),
    ("loads.nxx=0.1", "loads.nxx: Key 'nxx' not in 'LoadsConfig'"),
])
def test_bad_override_fails_on_the_command_line(tmp_path, monkeypatch, capsys, override, message):
    with pytest.raises(SystemExit) as e:
        hydra_main(monkeypatch, override, f"hydra.run.dir={tmp_path / 'run'}")
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message.split("\n")[0].split("'")[0] in err and len(err.strip().splitlines()) <= 2
    assert not (tmp_path / "run").exists()


# -- the bc options name what they build ----------------------------------------------
BC_OPTIONS = ("clamped_clamped", "clamped_pinned", "pinned_pinned", "clamped_free", "rotation")
# Euler load P L²/B of each option's column (docs/model.md §4); clamped-pinned from tan(βL) = βL.
BC_EULER = {"clamped_free": math.pi ** 2 / 4, "pinned_pinned": math.pi ** 2, "clamped_pinned": 4.493409457909064 ** 2,
            "clamped_clamped": 4 * math.pi ** 2, "rotation": math.pi ** 2}


def test_bc_options_are_the_five_end_conditions():
    assert tuple(sorted(_options("bc"))) == tuple(sorted(BC_OPTIONS))
    built = {}
    for bc in BC_OPTIONS:
        for clamp in ("penalty", "joint"):
            m = cli.build_model(make_cfg(f"bc={bc}", f"bc.clamp={clamp}"))
            built[bc, clamp] = [(t.name, t.end) for t in m.terms if isinstance(t, tb.BoundaryCondition)]
    for clamp, name in (("penalty", "clamped"), ("joint", "clamped_joint")):
        assert built["clamped_clamped", clamp] == [(name, "both"), ("pinned", "far")]
        assert built["clamped_pinned", clamp] == [(name, "base"), ("pinned", "far")]
        assert built["pinned_pinned", clamp] == [("pinned", "far")]
        assert built["clamped_free", clamp] == [(name, "base")]
        assert built["rotation", clamp] == [(name, "both")]


@pytest.mark.parametrize("bc", BC_OPTIONS)
def test_bc_option_has_its_euler_load_through_the_config(bc):
    """Each option's critical load of one filament (bc.clamp=joint), built by the config
    builder, is its textbook Euler load to a few %: at n = 12 the joint clamp's discrete
    column is softer by -0.14% (clamped-free) to -2.3% (clamped-clamped), O(1/n²)
    (tests/test_boundary.py measures the order with the terms built directly)."""
    B, L, n = 0.7, 1.3, 12
    exact = BC_EULER[bc] * B / L ** 2
    cfg = make_cfg("lattice=cartesian", "lattice.l=1", "lattice.m=1", f"lattice.n={n}", f"lattice.length={L}",
                   f"material.b_int={B}", f"material.b_ext={B}", "material.k=0", "material.k_diag=0", "material.c1=0",
                   "material.c3=1e8", "loads.np=0", f"bc={bc}", "bc.clamp=joint")
    build = lambda P: cli.build_model(cfg, nx=P)  # noqa: E731
    assert [t.name for t in build(1.0).terms if t.name not in ("clamped_joint", "pinned")] == ["bending", "axial"]
    pc = tb.stability.critical_load(build, 0.85 * exact, 1.05 * exact, rtol=1e-7, method="dense")
    err = (pc - exact) / exact
    bound = {"clamped_clamped": 0.025, "clamped_pinned": 0.015}.get(bc, 0.007)
    assert -bound < err < 0, (bc, err)  # measured -0.0226, -0.0139, -0.0057, -0.0014, -0.0057


THESIS_ENDS = {"rotation": lambda c3: [tb.Clamped(c3)], "clamped_clamped": lambda c3: [tb.Clamped(c3), tb.Pinned(c3)]}


@pytest.mark.parametrize("scene", ["thesis/fig8_3_torsional", "thesis/fig6_7_rotation", "thesis/fig6_1_pinched"])
def test_thesis_scene_energy_is_the_thesis_clamp(scene):
    """The renamed bc options build what the thesis scenes had: the 4.3 column is the penalty
    clamp on both end edges and the pinned far end (now bc=clamped_clamped), the 6.2 rotation
    scenes the clamp alone (bc=rotation); the energy at a random state is the same to the last bit."""
    cfg = make_cfg(f"experiment={scene}", "bc.clamp=penalty", "material.scaling=thesis")
    m = cli.build_model(cfg)
    c3 = float(cfg.material.c3)
    bc = str(cfg.bc.kind)
    assert bc == ("rotation" if "rotation" in scene else "clamped_clamped")
    ref = tb.Model(m.lattice, [t for t in m.terms if not isinstance(t, tb.BoundaryCondition)],
                   boundary=THESIS_ENDS[bc](c3), scaling="thesis", dtype=m.dtype)
    q = m.initial_state(3, 0.2)
    assert float(m.energy(q)) == float(ref.energy(q))
    assert [t.name for t in m.terms] == [t.name for t in ref.terms]


def test_old_bc_names_fail_listing_the_new_ones(monkeypatch, capsys, tmp_path):
    from torchbundle.app import main as app_main

    monkeypatch.chdir(tmp_path)
    for old in ("clamped", "joint", "joint_pinned", "pinned"):
        with pytest.raises(SystemExit) as e:
            app_main.precheck([f"bc={old}"])
        assert e.value.code == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert lines[0] == f"torchbundle: error: bc={old}: no such bc", lines
        assert lines[1].strip() == "available: " + ", ".join(sorted(BC_OPTIONS)), lines


def test_bad_values_raise_naming_the_key(points_csv, tmp_path):
    with pytest.raises(ValueError, match="loads.np: radial_pinch acts on the .* not lattice=cartesian"):
        cli.build_model(make_cfg("lattice=cartesian", "loads.np=0.1"))
    with pytest.raises(ValueError, match="loads.ny/loads.nz: pinch acts on the cartesian lattices only"):
        cli.build_model(make_cfg("loads.ny=0.1"))
    with pytest.raises(ValueError, match="bc.twist: turns the pinned end: it needs a pinned end"):
        cli.build_model(make_cfg("bc=rotation", "bc.twist=0.1"))
    with pytest.raises(ConfigCompositionException, match="Could not find 'lattice/round'"):
        make_cfg("lattice=round")
    with pytest.raises(ConfigCompositionException, match="Could not find 'bc/glued'"):
        make_cfg("bc=glued")
    with pytest.raises(ConfigCompositionException) as e:
        make_cfg("dtype=float16")
    assert "Invalid value 'float16', expected one of [float64, float32]" in str(e.value.__cause__)
    with pytest.raises(ValueError, match="lattice.points_file: must be set"):
        cli.build_lattice(make_cfg("lattice=triangulated"))
    with pytest.raises(ValueError, match="lattice.points_file: no such file"):
        cli.build_lattice(make_cfg("lattice=triangulated", f"lattice.points_file={tmp_path / 'x.csv'}"))
    bad = tmp_path / "bad.csv"
    bad.write_text("y,z\n0,0\n1,oops\n")
    with pytest.raises(ValueError, match="line 3 is not numbers"):
        cli.read_points(bad)
    bad.write_text("0,0,1,4\n")
    with pytest.raises(ValueError, match="expected y, z or y, z, stiff"):
        cli.read_points(bad)
    with pytest.raises(ValueError, match="threads: must be an integer >= 1, got 0"):
        cli.run(make_cfg("threads=0"), outdir=tmp_path)
    with pytest.raises(TypeError, match="cfg must be an OmegaConf DictConfig"):
        cli.build_model({"lattice": {}})
    with pytest.raises(TypeError, match="unknown overrides \\['nxx'\\]"):
        cli.build_model(make_cfg(), nxx=1.0)
    with pytest.raises(ValueError, match="outdir: not inside a Hydra run"):
        cli.run(make_cfg(*TINY))


def test_triangulated_points_file_with_stiff_column(tmp_path):
    p = tmp_path / "pts.csv"
    p.write_text("# a square with a centre\ny,z,stiff\n0,0,1\n1,0,1\n1,1,0\n0,1,1\n0.5,0.5,0\n")
    lat = cli.build_lattice(make_cfg("lattice=triangulated", f"lattice.points_file={p}", "lattice.n=5"))
    assert isinstance(lat, tb.TriangulatedLattice) and lat.num_filaments == 5 and lat.n == 5
    assert lat.stiff.tolist() == [True, True, False, True, False]
    assert lat.boundary.tolist() == [True, True, True, True, False]  # the hull


# -- the model map ---------------------------------------------------------------
def cfg_value(key):
    if key.startswith("material."):  # the material group's default option
        return OmegaConf.select(OmegaConf.load(CONF / "material" / "per_length.yaml"), key.split(".", 1)[1])
    return OmegaConf.select(OmegaConf.load(CONF / "config.yaml"), key)


def test_build_model_assembles_only_nonzero_terms():
    names = lambda m: [t.name for t in m.terms]  # noqa: E731
    m = cli.build_model(make_cfg("loads.nx=0.3", "loads.np=0.1", "loads.nrot=0.0", "bc.clamp=penalty"))
    assert names(m) == ["bending", "springs", "non_overlap", "axial", "radial_pinch", "clamped", "pinned"]
    assert float(m.term("axial").force) == 0.3 and float(m.term("radial_pinch").force) == 0.1
    assert float(m.term("bending").b_ext) == cfg_value("material.b_ext")
    assert float(m.term("pinned").c3) == cfg_value("material.c3")
    m = cli.build_model(make_cfg("lattice=cartesian", "loads.nx=0", "loads.np=0", "loads.nz=0.02", "bc=pinned_pinned",
                                 "loads.nrot=0.01", "material.c1=0", "bc.twist=0.1"))
    assert names(m) == ["bending", "springs", "pinch", "rotation", "pinned"]
    assert float(m.term("pinch").force_y) == 0.0 and float(m.term("pinch").force_z) == 0.02
    assert float(m.term("pinned").twist) == 0.1
    m = cli.build_model(make_cfg("bc=rotation", "loads.np=0"))
    assert names(m) == ["bending", "springs", "non_overlap", "axial", "clamped_joint"]
    m = cli.build_model(make_cfg("dtype=float32"))
    assert m.dtype == torch.float32


def test_build_model_overrides_make_a_batch():
    cfg = make_cfg(*TINY, "bc.clamp=penalty")
    m = cli.build_model(cfg, nx=torch.tensor([0.0, 0.01, 0.02]), np=0.005, c3=50.0)
    assert m.batch_size() == 3 and float(m.term("radial_pinch").force) == 0.005
    assert float(m.term("clamped").c3) == 50.0
    q = m.initial_state([0, 1, 2])
    assert m.energy(q).shape == (3,)
    lat = tb.AxisymmetricLattice(2, 5, 6, 4.0)
    assert cli.build_model(cfg, lattice=lat).lattice.num_filaments == 10


# -- extension keys: terms and job ------------------------------------------------
class ConstantTerm(tb.EnergyTerm):
    """A user's term: a constant energy ``coef`` (placed by Hydra ``_target_``)."""

    name = "constant"

    def __init__(self, coef=1.0):
        super().__init__()
        self.coefficient("coef", coef, nonnegative=False)

    def is_zero(self):
        return bool((self.coef == 0).all())

    def energy(self, geom):
        return self.coef * geom.x.new_ones(geom.batch_shape)


def job_probe(cfg, outdir):
    """An analysis job: ``job=test_cli.job_probe``."""
    (outdir / "probe.txt").write_text(str(cfg.params.get("value")))
    return {"value": cfg.params.get("value"), "label": "probe"}


def not_a_dict_job(cfg, outdir):
    return 3


def solving_job(cfg, outdir):
    """A job that solves the scene itself and adds a measure."""
    model = cli.build_model(cfg)
    result = cli.solve_scene(cfg, model)
    cli.write_outputs(outdir, cfg, model, result, extra={"label": "straight"})
    return {"measures": {"end_x": float(model.positions(result.q)[:, -1, 0].mean())}}


def with_terms(cfg, terms):
    # As an experiment config would set them (objects the command line cannot spell).
    OmegaConf.update(cfg, "terms", terms, merge=False)
    return cfg


def test_extra_terms_are_instantiated_and_appended(tmp_path):
    cfg = with_terms(make_cfg(*TINY, "render=off"), [{"_target_": "test_cli.ConstantTerm", "coef": 2.5}])
    m = cli.build_model(cfg)
    assert m.terms[-3].name == "constant" and float(m.term("constant").coef) == 2.5
    s = cli.run(cfg, outdir=tmp_path)
    assert s["energies"]["constant"] == 2.5
    zero = cli.build_model(with_terms(make_cfg(*TINY), [{"_target_": "test_cli.ConstantTerm", "coef": 0}]))
    assert zero.term("constant") is None  # a zero coefficient is not assembled
    with pytest.raises(TypeError, match=r"terms\[0\]: collections.OrderedDict made a OrderedDict"):
        cli.build_model(with_terms(make_cfg(*TINY), [{"_target_": "collections.OrderedDict"}]))
    with pytest.raises(ValueError, match=r"terms\[0\] must be a mapping with a _target_"):
        cli.build_model(with_terms(make_cfg(*TINY), [3]))


def test_job_dispatch(tmp_path):
    cfg = make_cfg("job=test_cli.job_probe", "+params.value=7")
    s = cli.run(cfg, outdir=tmp_path)
    assert s["value"] == 7 and s["label"] == "probe" and s["job"] == "test_cli.job_probe"
    assert (tmp_path / "probe.txt").read_text() == "7"
    assert json.loads((tmp_path / "summary.json").read_text())["value"] == 7
    assert not (tmp_path / "result.npz").exists()
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "summary.json").write_text('{"stale": true}')  # from a run of another config
    s = cli.run(make_cfg(*TINY, "render=off", "job=test_cli.solving_job"), outdir=tmp_path / "d")
    assert "stale" not in s
    assert s["label"] == "straight" and s["converged"] is True and 0 < s["measures"]["end_x"] <= 4.0
    assert json.loads((tmp_path / "d" / "summary.json").read_text()) == s
    assert tb.load_result(tmp_path / "d" / "result.npz").q.shape == (2, 8, 6)
    with pytest.raises(ValueError, match="job: cannot import 'test_cli.nope'"):
        cli.run(make_cfg("job=test_cli.nope", "resume=false"), outdir=tmp_path / "b")
    with pytest.raises(TypeError, match="must return a dict"):
        cli.run(make_cfg("job=test_cli.not_a_dict_job"), outdir=tmp_path / "c")
    assert not (tmp_path / "c" / "summary.json").exists()


# -- end to end -----------------------------------------------------------------
def test_run_end_to_end_in_process(tmp_path, caplog):
    cfg = make_cfg(*TINY, "render=on", "render.size=[600,300]",
                   "solver.log_every=2", f"outdir={tmp_path}")
    with caplog.at_level(logging.INFO, logger="torchbundle"):
        s = cli.run(cfg)
    for f in ("result.npz", "summary.json", "bundle.vtm", "bundle.png"):
        assert (tmp_path / f).is_file(), f
    assert s["converged"] is True and s["grad_rms"] <= 1e-4 and s["iterations"] >= 3
    assert s["loads"]["nx"] == 0.01 and s["lattice"]["l"] == 2 and s["num_filaments"] == 8
    assert s["files"] == {"result": "result.npz", "vtm": "bundle.vtm", "png": "bundle.png"}
    res = tb.load_result(tmp_path / "result.npz")
    model = cli.build_model(OmegaConf.create(res.config_yaml))
    q = torch.as_tensor(res.q)
    e = model.energies(q)
    assert list(e) == list(s["energies"]) == list(res.energies)
    for k, v in e.items():
        assert float(v) == pytest.approx(s["energies"][k], rel=1e-12, abs=1e-15)
    assert sum(s["energies"].values()) == pytest.approx(s["energy"], rel=1e-12)
    assert np.array_equal(res.positions, model.positions(q).numpy())
    msgs = [r.getMessage() for r in caplog.records]
    progress = [m for m in msgs if m.startswith("iter ")]
    assert len(progress) >= 2 and "grad_rms" in progress[0] and "energy" in progress[0]
    final = [m for m in msgs if m.startswith("done:")]
    assert len(final) == 1 and "status converged" in final[0] and "bending" in final[0]
    assert str(tmp_path / "bundle.png") in final[0] and str(tmp_path / "result.npz") in final[0]


def test_resume_skips_complete_and_redoes_incomplete(tmp_path, caplog):
    cfg = make_cfg(*TINY, "render=off")
    first = cli.run(cfg, outdir=tmp_path)
    stamp = (tmp_path / "result.npz").stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="torchbundle"):
        again = cli.run(cfg, outdir=tmp_path)
    assert again["skipped"] is True and again["energy"] == first["energy"]
    assert (tmp_path / "result.npz").stat().st_mtime_ns == stamp
    assert any("skipping" in r.getMessage() for r in caplog.records)
    # A crashed run (no summary.json) is redone.
    (tmp_path / "summary.json").unlink()
    redo = cli.run(cfg, outdir=tmp_path)
    assert "skipped" not in redo and (tmp_path / "summary.json").exists()
    # A different scene in the same folder is not mistaken for this one.
    other = cli.run(make_cfg(*TINY, "render=off", "loads.nx=0.02"), outdir=tmp_path)
    assert "skipped" not in other and other["loads"]["nx"] == 0.02
    # resume=false always reruns.
    assert "skipped" not in cli.run(make_cfg(*TINY, "render=off", "loads.nx=0.02", "resume=false"),
                                    outdir=tmp_path)


def test_progress_log_every_n_iterations():
    lines = []

    class L:
        def info(self, fmt, *args):
            lines.append(fmt % args)

    p = cli.ProgressLog(every=3, seconds=1e9, logger=L())
    for i in range(1, 10):
        p(tb.IterationInfo(i, 1.0 / i, 0.1 / i, 0.01 * i, 2 * i))
    # the first call (no line yet) and iterations 3, 6, 9
    assert len(lines) == 4 and lines[1].startswith("iter      3") and "evals 6" in lines[1]


def test_cli_subprocess_end_to_end(tmp_path):
    run_dir = tmp_path / "run"
    p = python("-m", "torchbundle", *TINY, "render=off", "name=sub", f"hydra.run.dir={run_dir}")
    assert p.returncode == 0, p.stderr[-3000:]
    out = p.stdout + p.stderr
    assert "done:" in out and str(run_dir / "result.npz") in out
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["name"] == "sub" and s["converged"] is True
    assert (run_dir / ".hydra" / "config.yaml").is_file() and (run_dir / "bundle.vtm").is_file()
    assert "iter " in (run_dir / "torchbundle.log").read_text()  # progress lines reach Hydra's log file
    assert tb.load_result(run_dir / "result.npz").config.lattice.n == 6


def hydra_main(monkeypatch, *args):
    """``torchbundle ARGS`` in this process (saves a Python start-up per call)."""
    from torchbundle.__main__ import main

    monkeypatch.setattr(sys, "argv", ["torchbundle", *args])
    main()


@pytest.mark.parametrize("launcher", ["basic", "joblib"])
def test_multirun_sweep_collect_and_resume(tmp_path, launcher, monkeypatch, capsys):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    sweep = tmp_path / "sweep"
    args = ["-m", *TINY, "render=off", "loads.nx=0.0,0.01", f"hydra.sweep.dir={sweep}"]
    if launcher == "joblib":
        args += ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"]
    hydra_main(monkeypatch, *args)
    summaries = sorted(sweep.rglob("summary.json"))
    assert len(summaries) == 2
    assert "loads.nx=0.0," in summaries[0].parent.name and "loads.nx=0.01," in summaries[1].parent.name
    records = [json.loads(s.read_text()) for s in summaries]
    nx = [r["loads"]["nx"] for r in records]
    assert nx == [0.0, 0.01] and all(r["threads"] == 1 for r in records)  # one torch thread a job
    out, rows = collect.collect(sweep)
    with open(out) as f:
        table = list(csv.DictReader(f))
    assert len(table) == 2 and [float(r["loads.nx"]) for r in table] == nx
    assert {"path", "energy", "energies.bending", "converged", "wall_time", "iterations"} <= set(table[0])
    if launcher == "basic":
        # A rerun of the same sweep skips the finished scene and redoes the unfinished one.
        summaries[1].unlink()
        capsys.readouterr()
        hydra_main(monkeypatch, *args)
        log = capsys.readouterr()
        log = log.out + log.err
        assert log.count("skipping") == 1 and log.count("done:") == 1, log
        assert summaries[1].exists()


def test_scene_dirname():
    from torchbundle.app.config import scene_dirname

    assert scene_dirname("loads.nx=0.4,lattice.n=6") == "loads.nx=0.4,lattice.n=6"
    assert scene_dirname("experiment=thesis/fig6_4") == "experiment=thesis_fig6_4"
    assert scene_dirname("") == "default"
    a, b = scene_dirname("x" * 300 + "1"), scene_dirname("x" * 300 + "2")
    assert len(a) == 120 and a != b and a == scene_dirname("x" * 300 + "1")


def test_collect_command_line(tmp_path, capsys):
    for i, nx in enumerate((0.1, 0.2)):
        d = tmp_path / f"job{i}"
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"energy": i, "loads": {"nx": nx}, "energies": {"bending": 1.0}}))
    assert collect.main([str(tmp_path), "-o", str(tmp_path / "t.csv")]) == 0
    assert "2 scenes" in capsys.readouterr().out
    rows = list(csv.DictReader(open(tmp_path / "t.csv")))
    assert rows[1] == {"path": "job1", "energy": "1", "loads.nx": "0.2", "energies.bending": "1.0"}
    assert collect.main([str(tmp_path / "empty")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert collect.main([str(tmp_path / "empty")]) == 2
    assert "no summary.json" in capsys.readouterr().err


@pytest.mark.slow
def test_multirun_submitit_local(tmp_path):
    sweep = tmp_path / "sweep"
    p = python("-m", "torchbundle", "-m", *TINY, "render=off", "loads.nx=0.0,0.01", f"hydra.sweep.dir={sweep}",
               "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=5", timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    assert len(list(sweep.rglob("summary.json"))) == 2


def test_solver_compile_compiles_the_model_before_the_solve(monkeypatch):
    """solver.compile=true hands the model to tb.compile before the solve (then
    auto finds it compiled); the default leaves it eager."""
    import torchbundle.compiling as compiling
    seen = []
    monkeypatch.setattr(compiling, "compile", lambda m: seen.append(m) or m)
    cfg = make_cfg(*TINY, "render=off")
    assert cfg.solver.compile is False
    model = cli.build_model(cfg)
    cli.solve_scene(cfg, model)
    assert seen == []
    cfg = make_cfg(*TINY, "render=off", "solver.compile=true")
    model = cli.build_model(cfg)
    res = cli.solve_scene(cfg, model)
    assert seen == [model] and bool(res.converged)
    with pytest.raises(Exception, match="compile"):
        make_cfg(*TINY, "solver.compile=maybe")


def test_tb_per_node_reads_a_thesis_load_per_node_and_names_what_it_needs():
    """``${tb_per_node:v}``: v * thesis_n / L per unit length with scaling=per_length (the same
    total force as v on each of thesis_n nodes), v itself with scaling=thesis."""
    from torchbundle.app.config import per_node

    cfg = make_cfg("experiment=thesis/fig8_3_torsional", "lattice.length=2.0", "material.thesis_n=10")
    assert cfg.loads.np == pytest.approx(0.1 * 10 / 2.0, rel=1e-15)
    assert make_cfg("experiment=thesis/fig8_3_torsional", "material.scaling=thesis").loads.np == 0.1
    # a literal override is per unit length; the resolver can be quoted on the command line
    assert make_cfg("loads.np=0.5").loads.np == 0.5
    assert make_cfg("lattice.length=1.5", "loads.np=${tb_per_node:0.2}").loads.np == pytest.approx(1.6)
    # the model gets the per-length value: the total pinch force equals the per-node one at thesis_n nodes
    m = cli.build_model(make_cfg("experiment=thesis/fig8_3_torsional"))
    assert float(m.term("radial_pinch").force) == pytest.approx(0.1 * 12 / m.lattice.length)
    with pytest.raises(ValueError, match="tb_per_node: a per-node value needs lattice.length to convert it"):
        per_node(0.1, _root_=OmegaConf.create({"material": {"scaling": "per_length", "thesis_n": 12}}))
    with pytest.raises(ValueError, match="tb_per_node: lattice.length must be > 0, got -1.0"):
        per_node(0.1, _root_=OmegaConf.create({"material": {"scaling": "per_length"}, "lattice": {"length": -1}}))


def test_material_thesis_per_node_is_the_2026_calibration():
    """material=thesis_per_node rebuilds the per-node model the thesis scenes had before the
    recalibration: per-node sums, chiral cut, penalty clamp, K = 0.07, C1 = 1e-3 and the length
    L = 1.4 it was calibrated at, by itself (energy to the bit at a random state against the model
    written out by hand)."""
    cfg = make_cfg("experiment=thesis/fig8_3_torsional", "material=thesis_per_node")
    assert str(cfg.bc.clamp.value) == "penalty" and cfg.loads.np == 0.1 and cfg.lattice.length == 1.4
    m = cli.build_model(cfg)
    lat = tb.AxisymmetricLattice(5, 15, 12, 1.4)
    ref = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.07), tb.NonOverlap(1e-3, 4.0, cut="thesis"),
                         tb.AxialLoad(0.4), tb.RadialPinchLoad(0.1)],
                   boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], scaling="thesis")
    q = ref.initial_state(2, 0.2)
    assert float(m.energy(q)) == float(ref.energy(q))
    # and the default is the recalibrated per-length model, its own numbers
    d = cli.build_model(make_cfg("experiment=thesis/fig8_3_torsional"))
    assert d.scaling == "per_length" and d.lattice.length == 1.15
    assert [type(t).__name__ for t in d.terms][-2:] == ["ClampedJoint", "Pinned"]
    assert float(d.term("springs").k) == 0.15 and float(d.term("non_overlap").c1) == 0.1
