"""One source for every default (torchbundle/defaults.py): the material presets, the choice
lists and the tolerances, against every place that writes them out, the YAML files under
torchbundle/conf, the command line's schema (torchbundle/app/config.py) and the Python
signatures."""
import ast
import dataclasses
import inspect
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import MISSING, OmegaConf

import torchbundle as tb
import torchbundle.render  # noqa: F401  tb.render (PyVista is imported only to draw)
import torchbundle.twist  # noqa: F401  tb.twist
from torchbundle import defaults as D
from torchbundle.app import cli
from torchbundle.app import config as C

CONF = Path(tb.__file__).resolve().parent / "conf"
EMPTY = inspect.Parameter.empty


def make_cfg(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


def default(fn, arg):
    return inspect.signature(fn).parameters[arg].default


def plain(v):
    return C.plain(v) if not OmegaConf.is_config(v) else OmegaConf.to_container(v, resolve=True)


# -- the material presets ----------------------------------------------------------------
MATERIAL_FIELDS = [f.name for f in dataclasses.fields(D.Material) if f.name != "name"]


def test_the_material_group_is_the_library_presets():
    assert sorted(p.stem for p in (CONF / "material").glob("*.yaml")) == sorted(D.MATERIALS)
    assert D.MATERIAL is D.PER_LENGTH and D.MATERIALS["per_length"] is D.PER_LENGTH


@pytest.mark.parametrize("name", sorted(D.MATERIALS))
def test_a_material_option_composes_to_its_preset(name):
    """Every field of the preset, as the composed config carries it (the clamp is bc.clamp)."""
    preset = D.MATERIALS[name]
    cfg = make_cfg(f"material={name}")
    for f in MATERIAL_FIELDS:
        got = cfg.bc.clamp if f == "clamp" else cfg.material[f]
        assert plain(got) == (dict(preset.lattice_length) if f == "lattice_length" else getattr(preset, f)), (name, f)
    # and the file writes nothing the preset does not hold
    raw = OmegaConf.load(CONF / "material" / f"{name}.yaml")
    raw = raw.material if "material" in raw else raw
    assert set(raw) <= set(MATERIAL_FIELDS), set(raw) - set(MATERIAL_FIELDS)


def test_each_coefficient_is_a_shared_default_or_required():
    """A coefficient both calibrations give the same value is the default of its argument; one
    they do not (k, c1: per unit length against per node) has none, so a caller says which."""
    takes = {"b_int": [(tb.Bending, "b_int")], "b_ext": [(tb.Bending, "b_ext")], "k": [(tb.Springs, "k")],
             "c1": [(tb.NonOverlap, "c1")], "c2": [(tb.NonOverlap, "c2")],
             "c3": [(tb.Pinned, "c3"), (tb.Clamped, "c3"), (tb.boundary.clamp, "c3")]}
    assert set(takes) | {"k_diag"} == set(D.Material.COEFFICIENTS) == set(cli.MATERIAL_KEYS)
    branches = {"shared": [], "required": []}
    for key, args in takes.items():
        values = {getattr(m, key) for m in D.MATERIALS.values()}
        for fn, arg in args:
            if len(values) == 1:
                assert default(fn, arg) == next(iter(values)), (key, fn)
            else:
                assert default(fn, arg) is EMPTY, (key, fn, values)
        branches["shared" if len(values) == 1 else "required"].append(key)
    assert branches == {"shared": ["b_int", "b_ext", "c2", "c3"], "required": ["k", "c1"]}
    # k_diag's default None is not a value but "the same as k" (both presets' k_diag follow from that)
    assert default(tb.Springs, "k_diag") is None and float(tb.Springs(0.5).k_diag) == 0.5
    # the choices default to the default material's
    assert default(tb.Model, "scaling") == D.MATERIAL.scaling == plain(C.MaterialConfig().scaling)
    assert default(tb.NonOverlap, "cut") == D.MATERIAL.cut == plain(C.MaterialConfig().cut)
    assert default(tb.boundary.clamp, "kind") == D.MATERIAL.clamp == plain(C.BCConfig().clamp)
    assert default(tb.NonOverlap, "signed") is D.MATERIAL.signed is C.MaterialConfig().signed
    assert C.MaterialConfig().thesis_n == D.THESIS_N == D.MATERIAL.thesis_n
    assert C.MaterialConfig().lattice_length == dict(D.MATERIAL.lattice_length)


def test_required_coefficients_name_themselves():
    with pytest.raises(TypeError, match=r"missing 1 required positional argument: 'k'"):
        tb.Springs()
    with pytest.raises(TypeError, match=r"missing 1 required positional argument: 'c1'"):
        tb.NonOverlap(c2=4.0)


def test_the_changed_defaults_are_the_calibrated_ones():
    # what a signature left alone now gives: the calibrations' shared values and the catalogue's
    assert float(tb.Pinned().c3) == float(tb.Clamped().c3) == 100.0
    assert float(tb.NonOverlap(0.1).c2) == 4.0
    assert isinstance(tb.boundary.clamp(), tb.ClampedJoint)
    c = tb.Containment()
    assert float(c.c) == 100.0 and c.margin == 0.05


@pytest.mark.parametrize("name", sorted(D.MATERIALS))
@pytest.mark.parametrize("kind", D.CALIBRATED_LATTICES)
def test_a_preset_brings_its_lattice_lengths(name, kind):
    """material=thesis_per_node alone rebuilds the 2026 per-node scenes' lengths (1.4, 2.5), and
    per_length its own (1.15, 1.9); the per-node loads are read at that length."""
    preset = D.MATERIALS[name]
    L = preset.lattice_length[kind]
    cfg = make_cfg(f"material={name}", f"lattice={kind}")  # loads.np: ${tb_per_node:0.1} (conf/config.yaml)
    assert cfg.lattice.length == L and cli.build_lattice(cfg).length == L
    assert cfg.loads.np == pytest.approx(0.1 if preset.scaling == "thesis" else 0.1 * D.THESIS_N / L, rel=1e-15)
    # a length of one's own still wins
    assert make_cfg(f"material={name}", f"lattice={kind}", "lattice.length=2.0").lattice.length == 2.0
    # and a calibration's length is part of the config hash (a resumed run sees the change)
    other = make_cfg(f"material={name}", f"lattice={kind}", f"material.lattice_length.{kind}=3.0")
    assert other.lattice.length == 3.0 and cli.config_hash(other) != cli.config_hash(cfg)


def test_the_2026_lengths_are_the_ones_the_per_node_tests_use():
    # experiments/calibration/remeasure.py rebuilt the per-node scenes at these lengths
    assert dict(D.THESIS_PER_NODE.lattice_length) == {"axisymmetric": 1.4, "cartesian": 2.5}
    assert dict(D.PER_LENGTH.lattice_length) == {"axisymmetric": 1.15, "cartesian": 1.9}
    for f in ("fit/recover_material", "custom_term", "analysis/breakthrough_np02", "analysis/phase_diagram_asm",
              "twist/asm_twist_sweep"):
        assert make_cfg(f"experiment={f}").lattice.length == 1.4, f


def test_a_material_of_ones_own_without_lengths_gets_the_default_ones(tmp_path):
    (tmp_path / "material").mkdir()
    (tmp_path / "material" / "mine.yaml").write_text(
        "b_int: 0.02\nb_ext: 0.2\nk: 0.1\nc1: 0.1\nc2: 4.0\nc3: 100.0\n")
    cfg = make_cfg(f"hydra.searchpath=[file://{tmp_path}]", "material=mine")
    assert cfg.material.b_int == 0.02 and cfg.lattice.length == D.PER_LENGTH.lattice_length["axisymmetric"]


def test_bad_lattice_lengths_name_their_key():
    msg = r"^material\.lattice_length\.axisymmetric: length must be finite and > 0, got -1\.0$"
    with pytest.raises(cli.ConfigError, match=msg):
        cli.build_lattice(make_cfg("material.lattice_length.axisymmetric=-1"))
    with pytest.raises(ConfigCompositionException) as e:
        make_cfg("material.lattice_length.cartesian=abc")
    assert "Value 'abc' of type 'str' could not be converted to Float" in str(e.value.__cause__)


def test_a_material_preset_refuses_what_it_cannot_be():
    ok = dict(name="x", b_int=1.0, b_ext=1.0, k=1.0, k_diag=None, c1=1.0, c2=1.0, c3=1.0, scaling="thesis",
              cut="thesis", clamp="joint", lattice_length={"axisymmetric": 1.0, "cartesian": 1.0})
    assert D.Material(**ok).lattice_length["cartesian"] == 1.0
    for key, bad, msg in (("scaling", "node", r"scaling must be one of \('per_length', 'thesis'\), got 'node'"),
                          ("cut", "left", r"cut must be one of \('achiral', 'thesis'\), got 'left'"),
                          ("clamp", "glue", r"clamp must be one of \('penalty', 'joint'\), got 'glue'"),
                          ("lattice_length", {"axisymmetric": 1.0},
                           r"lattice_length must give \('axisymmetric', 'cartesian'\), got \['axisymmetric'\]")):
        with pytest.raises(ValueError, match=msg):
            D.Material(**{**ok, key: bad})
    with pytest.raises(TypeError):  # a preset is read-only, its lengths too
        D.PER_LENGTH.lattice_length["axisymmetric"] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        D.PER_LENGTH.k = 1.0


# -- tolerances and the per-node resolution -----------------------------------------------------
SOLVER_OPTIONS = sorted(p.stem for p in (CONF / "solver").glob("*.yaml"))


@pytest.mark.parametrize("option", SOLVER_OPTIONS)
def test_every_solver_option_takes_the_library_gtol(option):
    assert make_cfg(f"solver={option}").solver.gtol == D.GTOL
    assert "gtol" not in OmegaConf.load(CONF / "solver" / f"{option}.yaml")  # written once, in the library


def test_gtol_and_thesis_n_have_one_source():
    for fn in (tb.minimize, tb.solvers.batched.batched_lbfgs, tb.continuation, tb.seed_consistency,
               tb.twist.sweep):
        assert default(fn, "gtol") == D.GTOL, fn
    assert C.SolverConfig().gtol == D.GTOL
    # the per-node resolver reads at THESIS_N when a config does not say
    root = OmegaConf.create({"material": {"scaling": "per_length"}, "lattice": {"length": 2.0}})
    assert C.per_node(0.1, _root_=root) == pytest.approx(0.1 * D.THESIS_N / 2.0, rel=1e-15)
    # no literal 1e-5 gtol or 12 thesis_n is left in the package's code or configs
    assert not _literals(CONF.parent), "\n".join(_literals(CONF.parent))


def _literals(root: Path) -> list[str]:
    """Where a file under ``root`` (defaults.py aside) writes the value of GTOL or THESIS_N for
    ``gtol``/``thesis_n``: a default, keyword, dict entry or assignment in Python (a call that
    names ``material.thesis_n`` beside a 12), a key in YAML."""
    def num(node, value):
        return isinstance(node, ast.Constant) and type(node.value) in (int, float) and node.value == value

    watched = {"gtol": D.GTOL, "thesis_n": D.THESIS_N}
    out = []
    for path in sorted(root.rglob("*.py")):
        if path.name == "defaults.py":
            continue
        where = path.relative_to(root.parent)
        for node in ast.walk(ast.parse(path.read_text())):
            pairs = []
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = node.args
                pos = a.posonlyargs + a.args
                pairs += list(zip([x.arg for x in pos[len(pos) - len(a.defaults):]], a.defaults))
                pairs += [(x.arg, d) for x, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
            elif isinstance(node, ast.Call):
                pairs += [(k.arg, k.value) for k in node.keywords]
                consts = [c for c in ast.walk(node) if isinstance(c, ast.Constant)]
                if any(c.value == "material.thesis_n" for c in consts) and any(num(c, D.THESIS_N) for c in consts):
                    out.append(f"{where}:{node.lineno}: a 12 beside material.thesis_n")
            elif isinstance(node, ast.Dict):
                pairs += [(k.value, v) for k, v in zip(node.keys, node.values) if isinstance(k, ast.Constant)]
            elif isinstance(node, (ast.Assign, ast.AnnAssign)):
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                pairs += [(getattr(t, "id", None), node.value) for t in targets]
            out += [f"{where}:{node.lineno}: {k} = {v.value}" for k, v in pairs
                    if k in watched and num(v, watched[k])]
    for path in sorted(root.rglob("*.yaml")):
        def walk(v, trail):
            if isinstance(v, dict):
                for k, x in v.items():
                    if k in watched and x == watched[k]:
                        out.append(f"{path.relative_to(root.parent)}: {'.'.join(trail + [k])}: {x}")
                    walk(x, trail + [str(k)])
            elif isinstance(v, list):
                for x in v:
                    walk(x, trail)
        walk(OmegaConf.to_container(OmegaConf.load(path), resolve=False), [])
    return out


def test_the_literal_scan_sees_each_form(tmp_path):
    # The check above would pass vacuously if the scan missed a form: each one is seen.
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(
        "def f(gtol=1e-5): pass\n"
        "def g(*, gtol: float = 1e-05): pass\n"
        "h(gtol=1e-5)\n"
        "p = {'gtol': 1e-5}\n"
        "thesis_n: int = 12\n"
        "OmegaConf.select(root, 'material.thesis_n', default=12)\n"
        "ok = {'gtol': 1e-7, 'n': 12}\n")
    (tmp_path / "pkg" / "s.yaml").write_text("solver:\n  gtol: 1.0e-5\nmaterial:\n  thesis_n: 12\n  k: 12\n")
    found = _literals(tmp_path / "pkg")
    assert sorted(f.split(": ", 1)[1] for f in found) == sorted([
        "gtol = 1e-05", "gtol = 1e-05", "gtol = 1e-05", "gtol = 1e-05", "a 12 beside material.thesis_n",
        "thesis_n = 12", "solver.gtol: 1e-05", "material.thesis_n: 12"]), found


# -- the choice lists ---------------------------------------------------------------------------
CHOICES = [("SolverMethod", lambda: tb.solvers.registry.names()),
           ("Coordinates", lambda: tb.solvers.dispatch.COORDINATES),
           ("RenderField", lambda: tb.render.FIELDS), ("Scaling", lambda: tb.energy.base.SCALINGS),
           ("Cut", lambda: tb.energy.non_overlap.CUTS), ("Clamp", lambda: tb.boundary.CLAMPS),
           ("DType", lambda: D.DTYPES)]


@pytest.mark.parametrize("enum_name, values", CHOICES, ids=[c[0] for c in CHOICES])
def test_each_choice_enum_is_built_from_the_library_tuple(enum_name, values):
    assert tuple(m.value for m in getattr(C, enum_name)) == tuple(values())


def test_the_choice_tuples_are_one_object_each():
    assert tb.render.FIELDS is D.RENDER_FIELDS and tb.energy.base.SCALINGS is D.SCALINGS
    assert tb.energy.non_overlap.CUTS is D.CUTS and tb.boundary.CLAMPS is D.CLAMPS and C.DTYPES is D.DTYPES
    # the schema writes no choice of its own: every enum is made by _choices from a tuple
    tree = ast.parse(Path(C.__file__).read_text())
    own = [n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)
           and any(getattr(b, "id", None) in ("_Choice", "Enum") for b in n.bases) and n.name != "_Choice"]
    assert own == []


def test_a_bad_choice_fails_at_compose_with_the_library_values():
    with pytest.raises(ConfigCompositionException) as e:
        make_cfg("bc.clamp=glue")
    assert "Invalid value 'glue', expected one of [penalty, joint]" in str(e.value.__cause__)
    with pytest.raises(ConfigCompositionException) as e:
        make_cfg("dtype=float16")
    assert "Invalid value 'float16', expected one of [float64, float32]" in str(e.value.__cause__)


# -- every schema default against the signature it feeds -----------------------------------------
def _schema_against(schema, fn, rename=None, skip=()):
    """Each field of ``schema`` that ``fn`` takes: the schema's default is the signature's, a
    required argument is MISSING in the schema; returns how many fields were compared."""
    params = inspect.signature(fn).parameters
    compared = 0
    for f in dataclasses.fields(schema):
        arg = (rename or {}).get(f.name, f.name)
        if arg not in params or f.name in skip or f.name == "_target_":
            continue
        sig = params[arg].default
        val = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if sig is EMPTY:
            assert val == MISSING, (schema.__name__, f.name, val)
        else:
            val = plain(val)
            assert (list(sig) if isinstance(sig, tuple) else sig) == val, (schema.__name__, f.name, val, sig)
        compared += 1
    return compared


LATTICE_TARGETS = {"cartesian": (tb.CartesianLattice, 6), "axisymmetric": (tb.AxisymmetricLattice, 5),
                   "triangulated": (cli.triangulated_lattice, 3), "hexagonal": (tb.HexagonalLattice, 4)}


def test_the_schema_defaults_are_the_signatures():
    from hydra.utils import get_object

    assert set(LATTICE_TARGETS) == set(C.LATTICE_SCHEMAS) == set(C.LATTICE_KINDS)
    for kind, (target, fields) in LATTICE_TARGETS.items():
        assert get_object(OmegaConf.load(CONF / "lattice" / f"{kind}.yaml")._target_) is target
        assert _schema_against(C.LATTICE_SCHEMAS[kind], target) == fields, kind
    assert C.HexagonalLatticeConfig().rings == MISSING  # HexagonalLattice(rings) has no default
    assert _schema_against(C.SolverConfig, tb.minimize) == 9
    assert C.SolverConfig().amplitude == default(tb.Model.initial_state, "amplitude")
    assert _schema_against(C.RenderConfig, tb.render.render_figure) == 6
    loads = {"nx": (tb.AxialLoad, "force"), "ny": (tb.PinchLoad, "force_y"), "nz": (tb.PinchLoad, "force_z"),
             "np": (tb.RadialPinchLoad, "force"), "nrot": (tb.RotationLoad, "force")}
    assert set(loads) == {f.name for f in dataclasses.fields(C.LoadsConfig)}
    for key, (fn, arg) in loads.items():
        assert getattr(C.LoadsConfig(), key) == default(fn, arg), key
    assert C.BCConfig().twist == default(tb.Pinned, "twist")
    assert getattr(torch, plain(C.Config().dtype)) is default(tb.Model, "dtype")


CATALOGUE = sorted((CONF / "term_catalogue").glob("*.yaml"))


@pytest.mark.parametrize("path", CATALOGUE, ids=lambda p: p.stem)
def test_the_catalogue_writes_the_library_defaults(path):
    """A literal in the term catalogue is its constructor's default (a scene's own value is an
    interpolation of material.*, loads.* or bc.*, or an override in the experiment)."""
    from hydra.utils import get_object

    node = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    params = inspect.signature(get_object(node.pop("_target_"))).parameters
    for arg, val in node.items():
        assert arg in params, (path.stem, arg)
        if isinstance(val, str) and val.startswith("${"):
            continue
        assert params[arg].default == val, (path.stem, arg, val, params[arg].default)


def test_the_containment_catalogue_is_the_library_default():
    node = OmegaConf.load(CONF / "term_catalogue" / "containment.yaml")
    assert (node.c, node.margin) == (D.CONTAINMENT_C, D.CONTAINMENT_MARGIN)
    assert (default(tb.Containment, "c"), default(tb.Containment, "margin")) == (node.c, node.margin)


def test_defaults_sits_below_every_layer():
    """torchbundle/defaults.py imports only the standard library, so any layer may read it."""
    tree = ast.parse(Path(D.__file__).read_text())
    mods = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    mods += [("." * n.level) + (n.module or "") for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert mods and all(m.split(".")[0] in ("__future__", "dataclasses", "types", "typing") for m in mods), mods
