"""tb.testing: its helpers pass on every built-in term and fail on broken ones.

The broken terms below each violate exactly one property: a hand-made wrong
gradient, an energy that is not stationary at the reference state, and a
term that mixes the scenes of a batch. Each helper must catch its own case.
"""
import pytest
import torch

import torchbundle as tb
from torchbundle import testing as tbt


def builtin_terms():
    """Every built-in term and boundary condition, with generic coefficients.

    Returns (term, stationary at q = 0 with zero energy, stationary only)."""
    return [
        (tb.Bending(0.3, 2.0), True, True),
        (tb.Springs(0.7, k_diag=0.4), True, True),
        (tb.NonOverlap(0.05, 1.3), False, False),
        (tb.AxialLoad(0.6), True, True),  # work relative to the reference end: zero at q = 0
        (tb.PinchLoad(0.4, 0.25), False, False),
        (tb.RadialPinchLoad(0.35), False, False),
        (tb.RotationLoad(0.2), False, False),
        (tb.Pinned(3.0), True, True),
        (tb.Pinned(3.0, twist=0.3), False, False),
        (tb.Clamped(2.0), True, True),
        (tb.ClampedJoint(), True, True),
        (tb.Containment(50.0, margin=0.0), True, True),
    ]


IDS = [f"{type(t).__name__}-{i}" for i, (t, _, _) in enumerate(builtin_terms())]


@pytest.mark.parametrize("index", range(len(IDS)), ids=IDS)
def test_helpers_pass_on_every_builtin_term(index):
    term, zero_at_reference, stationary = builtin_terms()[index]
    tbt.assert_gradients(term, seeds=(0,))
    tbt.assert_batched_equals_loop(term)
    if zero_at_reference:
        tbt.assert_reference_stationary(term)
    elif stationary:
        tbt.assert_reference_stationary(term, zero_energy=False)
        with pytest.raises(AssertionError, match="energy at the reference state"):
            tbt.assert_reference_stationary(term)
    else:
        with pytest.raises(AssertionError, match="reference state"):
            tbt.assert_reference_stationary(term, zero_energy=False)


def test_helpers_cover_every_supported_builtin_lattice():
    seen = []

    class Spy(tb.EnergyTerm):
        name = "spy"

        def energy(self, geom):
            seen.append(geom.lattice.kind)
            return (geom.x[..., 1:] ** 2).sum((-1, -2, -3))

    tbt.assert_gradients(Spy(), seeds=(0,))
    assert set(seen) == {"cartesian", "axisymmetric", "triangulated"}
    seen.clear()
    tbt.assert_gradients(tb.PinchLoad(0.1, 0.2), seeds=(0,))  # cartesian only: no error on the others
    lat = tb.CartesianLattice(2, 3, 3, 1.0)
    tbt.assert_gradients(Spy(), lattice=lat, seeds=(0,))
    assert set(seen) == {"cartesian"}


def test_helpers_leave_the_callers_term_unbound():
    term = tb.Springs(0.7)
    tbt.assert_batched_equals_loop(term)
    assert not hasattr(term, "straight") and term.k.ndim == 0


def test_batched_coefficients_are_checked_as_given():
    term = tb.AxialLoad(torch.tensor([0.1, -0.2, 0.3, 0.5], dtype=torch.float64))
    tbt.assert_gradients(term, seeds=(0,))
    tbt.assert_batched_equals_loop(term)


# -- broken terms: each helper must fail --------------------------------------
class _WrongBackward(torch.autograd.Function):
    """``y = Σ x²`` with a hand-made gradient that is off by a factor 1.5."""

    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return (x ** 2).sum((-1, -2, -3))

    @staticmethod
    def backward(ctx, grad):
        (x,) = ctx.saved_tensors
        return grad[..., None, None, None] * 3.0 * x


class WrongGradient(tb.EnergyTerm):
    name = "wrong_gradient"

    def energy(self, geom):
        return _WrongBackward.apply(geom.x[..., 1:, :] - geom.lattice.reference_positions()[:, 1:])


class NotStationary(tb.EnergyTerm):
    """Zero at q = 0 but with slope there: ``Σ sin θ``."""

    name = "not_stationary"

    def energy(self, geom):
        return torch.sin(geom.theta).sum((-1, -2))


class MixesScenes(tb.EnergyTerm):
    """Each scene's energy leaks 10% of the batch mean into the others."""

    name = "mixes_scenes"

    def energy(self, geom):
        e = (geom.q ** 2).sum((-1, -2, -3))
        return e + 0.1 * e.mean()


class IgnoresSceneCoefficient(tb.EnergyTerm):
    """Uses the mean of a per-scene coefficient instead of each scene's own."""

    name = "ignores_scene"

    def __init__(self, c=1.0):
        super().__init__()
        self.coefficient("c", c, nonnegative=True)

    def energy(self, geom):
        return self.c.mean() * (geom.q ** 2).sum((-1, -2, -3))


class WrongShape(tb.EnergyTerm):
    name = "wrong_shape"

    def energy(self, geom):
        return (geom.q ** 2).sum(-1)  # forgets to sum over filaments


def test_assert_gradients_catches_a_wrong_hand_made_gradient():
    with pytest.raises(AssertionError, match="autograd's gradient differs from finite differences"):
        tbt.assert_gradients(WrongGradient())
    # ... and the same term passes the other two checks: the failure is the gradient's.
    tbt.assert_reference_stationary(WrongGradient())
    tbt.assert_batched_equals_loop(WrongGradient())


def test_assert_reference_stationary_catches_a_slope_at_reference():
    with pytest.raises(AssertionError, match="not stationary"):
        tbt.assert_reference_stationary(NotStationary())
    tbt.assert_gradients(NotStationary(), seeds=(0,))
    tbt.assert_batched_equals_loop(NotStationary())


def test_assert_batched_equals_loop_catches_mixed_scenes():
    with pytest.raises(AssertionError, match="mixes scenes"):
        tbt.assert_batched_equals_loop(MixesScenes())
    tbt.assert_gradients(MixesScenes(), seeds=(0,))
    tbt.assert_reference_stationary(MixesScenes())


def test_assert_batched_equals_loop_catches_a_misused_coefficient():
    tbt.assert_batched_equals_loop(IgnoresSceneCoefficient(2.0), vary_coefficients=False)
    with pytest.raises(AssertionError, match="one coefficient value per scene"):
        tbt.assert_batched_equals_loop(IgnoresSceneCoefficient(2.0))


class Tube(tb.EnergyTerm):
    """The README's tube term, written as before ``nonnegative`` was a keyword."""

    name = "tube"

    def __init__(self, c=1.0, **keywords):
        super().__init__()
        self.coefficient("c", c, **keywords)

    def energy(self, geom):
        return self.c * (geom.q ** 2).sum((-1, -2, -3))


@pytest.mark.parametrize("keywords, match", [
    ({}, r"^Tube\.c: coefficient\('c', \.\.\.\) needs nonnegative=True \(a stiffness or penalty, which must not "
         r"be negative\) or nonnegative=False \(a load, of either sign\), got None$"),
    (dict(nonnegative="yes"), r"needs nonnegative=True .* got 'yes'$"),
])
def test_coefficient_without_nonnegative_says_what_to_add(keywords, match):
    with pytest.raises(TypeError, match=match):
        Tube(1.0, **keywords)


def test_coefficient_nonnegative_is_checked_when_given():
    assert Tube(-1.0, nonnegative=False).c.item() == -1.0
    with pytest.raises(ValueError, match="Tube.c"):
        Tube(-1.0, nonnegative=True)


def test_wrong_energy_shape_is_reported():
    with pytest.raises(AssertionError, match=r"term WrongShape \(name 'wrong_shape'\): energy\(geom\) must return one "
                                             r"value per scene, shape \(2,\) .* got shape \(2, 2, 2\)"):
        tbt.assert_gradients(WrongShape(), lattice=tb.CartesianLattice(1, 2, 4, 1.0))


def test_bad_arguments():
    with pytest.raises(TypeError, match="term must be a torchbundle EnergyTerm"):
        tbt.assert_gradients(lambda geom: 0.0)
    with pytest.raises(TypeError, match="lattice must be a torchbundle Lattice"):
        tbt.assert_gradients(tb.Bending(), lattice="cartesian")

    class Odd(tb.EnergyTerm):
        name = "odd"
        supports = ("graded",)

        def energy(self, geom):
            return geom.q.sum((-1, -2, -3))

    with pytest.raises(ValueError, match=r"lattice: Odd.supports = \('graded',\) names no built-in lattice kind"):
        tbt.assert_reference_stationary(Odd())
    with pytest.raises(ValueError, match="Odd cannot be used on a cartesian lattice"):
        tbt.assert_gradients(Odd(), lattice=tb.CartesianLattice(2, 2, 3, 1.0))


def test_plugin_fixture(bundle_lattice, bundle_random_state):
    """The pytest11 plugin's fixtures: one small lattice of each kind."""
    model = tb.Model(bundle_lattice, [tb.Bending(1.0, 2.0)])
    q = bundle_random_state(model, 3)
    assert q.shape == (2, bundle_lattice.num_filaments, bundle_lattice.n)
    assert bundle_lattice.kind in tbt.KINDS


def test_custom_term_experiment_runs_end_to_end(tmp_path):
    """conf/experiment/custom_term.yaml places the user's ConfiningTube by
    _target_ and the built-in Containment from conf/term_catalogue; cli.run solves it."""
    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[
            "experiment=custom_term", "lattice.n=4", "solver=scipy", "solver.max_iter=30", "render=off",
            f"outdir={tmp_path}"])
    model = cli.build_model(cfg)
    names = [t.name for t in model.terms]
    assert "tube" in names and "containment" in names
    assert float(model.term("containment").c) == 100.0 and model.term("containment").margin == 0.05
    summary = cli.run(cfg)
    assert (tmp_path / "summary.json").is_file()
    assert "tube" in summary["energies"] and "containment" in summary["energies"]


@pytest.mark.parametrize("path", sorted((__import__("pathlib").Path(__file__).resolve().parent.parent
                                         / "torchbundle" / "conf" / "term_catalogue").glob("*.yaml")), ids=lambda p: p.stem)
def test_conf_terms_catalogue_instantiates(path):
    """Every conf/term_catalogue snippet is a _target_ node that makes the built-in
    EnergyTerm whose energy name is the file's name, and binds to a lattice."""
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    # The catalogue interpolates the scene's material and loads (one source of
    # defaults): resolve it against the packaged config.yaml's values.
    conf = path.parent.parent
    top = OmegaConf.load(conf / "config.yaml")
    material = OmegaConf.load(conf / "material" / "per_length.yaml")
    node = OmegaConf.merge({"material": {"signed": True, **material}, "loads": {**OmegaConf.to_container(top.loads, resolve=False), "ny": 0.1},
                            "bc": {"twist": 0.0, "clamp": "penalty"}, "lattice": {"length": 1.0},
                            "t": OmegaConf.load(path)})
    term = instantiate(node.t)
    # clamp.yaml is the bc options' clamp node: bc.clamp=penalty makes the thesis's Clamped
    expected = {"clamp": "clamped"}.get(path.stem, path.stem)
    assert isinstance(term, tb.EnergyTerm) and term.name == expected
    lat = tb.CartesianLattice(3, 3, 3, 1.0) if term.name == "pinch" else tb.AxisymmetricLattice(2, 5, 3, 1.0)
    extra = [tb.Bending()] if term.name == "clamped_joint" else []
    model = tb.Model(lat, extra + [term])
    assert torch.isfinite(model.energy(model.initial_state(0)))


def test_exports():
    import torchbundle.energy as energy

    assert tb.testing is tbt and energy.testing is tbt
    assert tb.Containment is energy.Containment
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        energy.nope
