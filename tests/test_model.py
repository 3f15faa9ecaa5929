import re

import pytest
import torch

import torchbundle as tb


def full_model(lat):
    load = tb.PinchLoad(0.1, 0.1) if lat.kind == "cartesian" else tb.RadialPinchLoad(0.1)
    return tb.Model(lat, [tb.Bending(1, 10), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.3), load,
                          tb.RotationLoad(0.01)], boundary=[tb.Clamped(100.0), tb.Pinned(100.0)])


def test_shapes_and_names(small_lattice):
    model = full_model(small_lattice)
    F, n = small_lattice.num_filaments, small_lattice.n
    q = model.initial_state(0)
    assert q.shape == (2, F, n) and q.dtype == torch.float64
    assert q.abs().max() <= 0.05
    assert model.positions(q).shape == (F, n + 1, 3)
    names = set(model.energies(q))
    assert {"bending", "springs", "non_overlap", "axial", "rotation", "pinned", "clamped"} <= names
    assert ("pinch" in names) == (small_lattice.kind == "cartesian")
    assert model.energy(q).item() == pytest.approx(sum(v.item() for v in model.energies(q).values()))


def test_batch_dimensions_and_per_scene_coefficients(small_lattice):
    model = full_model(small_lattice)
    q = model.initial_state([0, 1, 2])
    assert q.shape[0] == 3
    e = model.energy(q)
    assert e.shape == (3,)
    for s in range(3):
        assert e[s].item() == pytest.approx(model.energy(q[s]).item(), rel=1e-14)
    qq = q.reshape(1, 3, *q.shape[1:]).expand(2, 3, *q.shape[1:])
    assert model.energy(qq).shape == (2, 3)
    loads = torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64)
    batched = tb.Model(small_lattice, [tb.Bending(1, 10), tb.AxialLoad(loads)], boundary=tb.Pinned(10.0))
    assert batched.batch_size() == 3
    eb = batched.energy(q)
    for s in range(3):
        single = tb.Model(small_lattice, [tb.Bending(1, 10), tb.AxialLoad(float(loads[s]))], boundary=tb.Pinned(10.0))
        assert eb[s].item() == pytest.approx(single.energy(q[s]).item(), rel=1e-14)
        assert batched.select(s).energy(q[s]).item() == pytest.approx(eb[s].item(), rel=1e-14)


def test_float32_and_to(small_lattice):
    model = full_model(small_lattice)
    q = model.initial_state(3)
    e64 = model.energy(q)
    m32 = full_model(small_lattice).to(torch.float32)
    assert m32.lattice.base.dtype == torch.float32 and m32.lattice.pairs.dtype == torch.int64
    assert all(b.dtype in (torch.float32, torch.int64, torch.bool) for b in m32.buffers())
    e32 = m32.energy(q.float())
    assert e32.dtype == torch.float32
    assert e32.item() == pytest.approx(e64.item(), rel=1e-5)


def test_models_sharing_a_lattice_keep_their_own_dtype(small_lattice):
    """Model.to(dtype) converted the caller's lattice in place, so a second
    model built from it silently changed dtype (issue 23 item 18)."""
    other = full_model(small_lattice)
    q = other.initial_state(3)
    e64 = other.energy(q)
    full_model(small_lattice).to(torch.float32)
    tb.Model(small_lattice, [tb.Bending(1, 10)], dtype=torch.float32)
    assert small_lattice.base.dtype == torch.float64
    assert other.lattice.base.dtype == other.lattice.axis.dtype == torch.float64
    assert other.energy(q).dtype == torch.float64 and other.energy(q).item() == e64.item()


def test_initial_state_is_seeded():
    model = full_model(tb.CartesianLattice(2, 2, 4, 1.0))
    assert torch.equal(model.initial_state(5), model.initial_state(5))
    assert not torch.equal(model.initial_state(5), model.initial_state(6))
    with pytest.raises(ValueError, match="seed is required"):
        model.initial_state(None)


def test_parameter_state_with_any_torch_optimiser():
    """The model is optimiser-agnostic: a Parameter and torch.optim.Adam work too."""
    lat = tb.CartesianLattice(1, 1, 8, 1.0)
    model = tb.Model(lat, [tb.Bending(1.0, 1.0)], boundary=tb.Pinned(10.0))
    q = torch.nn.Parameter(model.initial_state(0))
    opt = torch.optim.Adam([q], lr=0.01)
    e0 = model.energy(q).item()
    for _ in range(200):
        opt.zero_grad()
        model.energy(q).backward()
        opt.step()
    assert model.energy(q).item() < 0.01 * e0


# Bad-input tests (sizes, coefficients, assembly, states, solver arguments) live in tests/test_bad_input.py.


# -- Model checks each term's output once, at construction, naming the term -----------------------
class _Custom(tb.EnergyTerm):
    """A term whose energy is ``fn(self, geom)``."""

    name = "custom"

    def __init__(self, fn, c=1.0):
        super().__init__()
        self.coefficient("c", c, nonnegative=True)
        self.fn = fn

    def energy(self, geom):
        return self.fn(self, geom)


def _good(t, geom):
    return t.c.to(geom.q.dtype).reshape(t.c.shape + (1,) * 2) .mul(geom.theta ** 2).sum((-1, -2))


BROKEN_TERMS = {
    "per filament (F,)": (lambda t, g: (g.theta ** 2).sum(-1), ValueError,
                          r"term _Custom \(name 'custom'\): energy\(geom\) must return one value per scene, "
                          r"shape \(2,\) .* got shape \(2, 6\)"),
    "whole batch summed": (lambda t, g: (g.theta ** 2).sum(), ValueError, r"shape \(2,\) .* got shape \(\)"),
    "a float": (lambda t, g: 1.5, TypeError, r"term _Custom \(name 'custom'\): energy\(geom\) must return a "
                                              r"torch.Tensor .* got float"),
    "a numpy array": (lambda t, g: (g.theta ** 2).sum((-1, -2)).detach().numpy(), TypeError, "got ndarray"),
    "detached": (lambda t, g: (g.theta ** 2).sum((-1, -2)).detach(), ValueError, "has no gradient path to q"),
    "depends on q through numpy": (lambda t, g: torch.as_tensor((g.theta.detach().numpy() ** 2).sum((-1, -2))),
                                   ValueError, "but changes with q"),
    "detached zero at the reference": (lambda t, g: (g.theta.detach() ** 2).sum((-1, -2)) * (1 + 0 * t.c), ValueError,
                                       r"no gradient path to q .* but changes with q"),
    "float64 in float32": (lambda t, g: (g.theta.double() ** 2).sum((-1, -2)), TypeError,
                           r"must be in the model's dtype torch.float32, got torch.float64"),
}


@pytest.mark.parametrize("case", list(BROKEN_TERMS))
def test_a_term_with_a_wrong_output_is_refused_at_construction(case):
    fn, error, message = BROKEN_TERMS[case]
    lat = tb.CartesianLattice(2, 3, 4, 2.0)
    with pytest.raises(error, match=message):
        tb.Model(lat, [tb.Bending(), _Custom(fn)], boundary=tb.Pinned(1e3), dtype=torch.float32)
    # the same model with a well-behaved term builds, in float32 and float64, and solves
    for dtype in (torch.float32, torch.float64):
        model = tb.Model(lat, [tb.Bending(), _Custom(_good)], boundary=tb.Pinned(1e3), dtype=dtype)
        assert model.energy(model.initial_state(0)).shape == ()


def test_a_constant_term_is_accepted_and_has_zero_gradient():
    """A term that does not depend on q (a probe, an energy offset) has no
    gradient path and needs none: Model accepts it, alone or with others."""
    lat = tb.CartesianLattice(1, 2, 4, 2.0)
    const = lambda t, g: t.c.to(g.q.dtype) * g.q.new_ones(g.batch_shape)  # noqa: E731
    alone = tb.Model(lat, [_Custom(const, c=2.5)])
    q = alone.initial_state(0)
    e, g = alone.energy_and_grad(q)
    assert e.item() == 2.5 and torch.equal(g, torch.zeros_like(q))
    model = tb.Model(lat, [tb.Bending(), _Custom(const, c=torch.tensor([1.0, 2.0], dtype=torch.float64))])
    e, g = model.energy_and_grad(model.initial_state([0, 1]))
    assert e.shape == (2,) and torch.isfinite(g).all()


def test_a_term_that_ignores_the_batch_of_its_coefficients_is_refused():
    """With per-scene coefficients (S = 3) the check runs on a batch of 3: a
    term that uses only the first scene's coefficient but returns one value
    for the whole batch is caught."""
    lat = tb.CartesianLattice(1, 2, 4, 2.0)
    mixes = lambda t, g: t.c[0].to(g.q.dtype) * (g.theta ** 2).sum()  # noqa: E731
    with pytest.raises(ValueError, match=r"shape \(3,\) for states of shape \(3, 2, 2, 4\), got shape \(\)"):
        tb.Model(lat, [_Custom(mixes, c=torch.tensor([1.0, 2.0, 3.0]))])
    model = tb.Model(lat, [_Custom(_good, c=torch.tensor([1.0, 2.0, 3.0]))])
    assert model.energy(model.initial_state([0, 1, 2])).shape == (3,)


def test_an_error_inside_a_term_names_the_term():
    def boom(t, g):
        raise IndexError("index 7 is out of bounds")

    with pytest.raises(IndexError, match="out of bounds") as err:
        tb.Model(tb.CartesianLattice(1, 2, 4, 2.0), [_Custom(boom)])
    assert any("_Custom (name 'custom')" in note for note in err.value.__notes__)


def test_skip_zero_models_still_build():
    """skip_zero drops terms before the check; the compiled path is checked
    by tests/test_performance.py on models built through this check."""
    lat = tb.AxisymmetricLattice(2, 4, 4, 2.0)
    terms = [tb.Bending(1.0, 10.0), tb.Springs(0.0), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.0)]
    model = tb.Model(lat, terms, boundary=tb.Pinned(100.0), skip_zero=True)
    assert [t.name for t in model.terms] == ["bending", "non_overlap", "pinned"]
    assert torch.isfinite(model.energy(model.initial_state(0)))


# -- coefficients that overflow the model's dtype ----------------------------------------------------
def test_a_coefficient_that_overflows_float32_is_refused_naming_term_and_coefficient():
    lat = tb.CartesianLattice(2, 2, 4, 2.0)
    with pytest.raises(ValueError, match=r"term AxialLoad \(name 'axial'\): coefficient force \(N_x\) = 1e\+39 "
                                         r"overflows the model's dtype torch.float32"):
        tb.Model(lat, [tb.Bending(), tb.AxialLoad(1e39)], dtype=torch.float32)
    with pytest.raises(ValueError, match=r"term Springs \(name 'springs'\): coefficient k = -?[0-9.e+]+ overflows"):
        tb.Model(lat, [tb.Bending(), tb.Springs(torch.tensor([1.0, 5e38], dtype=torch.float64))], dtype=torch.float32)
    with pytest.raises(ValueError, match=r"term Pinned \(name 'pinned'\): coefficient twist = -1e\+39"):
        tb.Model(lat, [tb.Bending()], boundary=tb.Pinned(1.0, twist=-1e39), dtype=torch.float32)
    # the same values are fine in float64, and the largest finite float32 is fine in float32
    model = tb.Model(lat, [tb.Bending(), tb.AxialLoad(1e39)])
    assert torch.isfinite(model.energy(model.initial_state(0)))
    big = torch.finfo(torch.float32).max
    model = tb.Model(lat, [tb.Bending(), tb.AxialLoad(big)], dtype=torch.float32)
    assert model.term("axial").force.item() == big


# -- batch shapes: q against the per-scene coefficients ---------------------------------------------
def _batched_model(S=3):
    lat = tb.CartesianLattice(1, 2, 4, 2.0)
    loads = torch.linspace(0.1, 0.3, S, dtype=torch.float64)
    return tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.AxialLoad(loads)], boundary=tb.Pinned(10.0))


def test_a_q_batch_that_does_not_match_the_coefficients_is_refused_naming_shapes():
    model = _batched_model(3)
    wrong = {
        "2 scenes for 3": model.initial_state([0, 1]),
        "5-D (3, 3, ...)": model.initial_state([0, 1, 2]).expand(3, 3, 2, 2, 4),
        "5-D (1, 3, ...)": model.initial_state([0, 1, 2])[None],
    }
    for case, q in wrong.items():
        shape = re.escape(str(tuple(q.shape)))
        for fn in (model.energy, model.energy_and_grad, model.energies):
            with pytest.raises(ValueError, match=rf"q has shape {shape} .* per-scene coefficients have S = 3 scenes: "
                                                 r"give q of shape \(3, 2, 2, 4\)"):
                fn(q)
    # positions depend on no coefficient: any batch
    assert model.positions(wrong["5-D (3, 3, ...)"]).shape == (3, 3, 2, 5, 3)


def test_one_state_is_shared_by_every_scene_of_a_batched_model():
    model = _batched_model(3)
    q = model.initial_state(7)
    e = model.energy(q)
    assert e.shape == (3,)
    for s in range(3):
        assert e[s].item() == pytest.approx(model.select(s).energy(q).item(), rel=1e-14)


def test_a_multi_dimensional_batch_without_per_scene_coefficients_equals_a_loop():
    """Documented: without per-scene coefficients a (A, B, 2, F, n) batch is
    A*B independent scenes, energies (A, B), each that of its state alone."""
    lat = tb.AxisymmetricLattice(1, 4, 4, 2.0)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.2)],
                     boundary=tb.Pinned(10.0))
    q = model.initial_state(list(range(6))).reshape(2, 3, *model.state_shape)
    e, g = model.energy_and_grad(q)
    assert e.shape == (2, 3) and g.shape == q.shape
    parts = model.energies(q)
    for a in range(2):
        for b in range(3):
            ea, ga = model.energy_and_grad(q[a, b])
            assert e[a, b].item() == pytest.approx(ea.item(), rel=1e-13)
            torch.testing.assert_close(g[a, b], ga, rtol=1e-12, atol=1e-14)
            for name, v in model.energies(q[a, b]).items():
                assert parts[name][a, b].item() == pytest.approx(v.item(), rel=1e-13, abs=1e-300)
