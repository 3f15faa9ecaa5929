"""Property-based checks over lattices, coefficients, dtypes, states and
batch shapes (issue 16), with hypothesis:

* energy and gradient are finite wherever the inputs are;
* a batch equals a loop over its scenes;
* every rejected input raises ValueError or TypeError naming the argument.

Each property runs twice: under the "tb-fast" profile (25 examples, in the
default test command) and under "tb-long" (500 examples, ``-m slow``). The
profiles are registered in tests/conftest.py; docs/reliability.md records
what the runs tried and found.
"""
import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import torchbundle as tb

FAST = settings(settings.get_profile("tb-fast"))
LONG = settings(settings.get_profile("tb-long"))
F64, F32 = torch.float64, torch.float32


def both_profiles(make):
    """(fast test, slow test): the property ``make()`` returns, under each profile."""
    return FAST(make()), pytest.mark.slow(LONG(make()))


# -- strategies -----------------------------------------------------------------------------------
@st.composite
def lattices(draw):
    kind = draw(st.sampled_from(["cartesian", "axisymmetric", "triangulated", "hexagonal"]))
    n = draw(st.integers(2, 5))
    length = draw(st.floats(0.5, 5.0))
    if kind == "cartesian":
        return tb.CartesianLattice(draw(st.integers(1, 3)), draw(st.integers(1, 3)), n, length,
                                   width=draw(st.floats(0.3, 2.0)), height=draw(st.floats(0.3, 2.0)))
    if kind == "axisymmetric":
        return tb.AxisymmetricLattice(draw(st.integers(1, 2)), draw(st.integers(3, 6)), n, length,
                                      radius=draw(st.floats(0.3, 2.0)))
    if kind == "hexagonal":
        return tb.HexagonalLattice(draw(st.integers(1, 2)), n, length, spacing=draw(st.floats(0.3, 2.0)))
    # a jittered grid: well-shaped triangles (random points give slivers, refused as degenerate)
    side = draw(st.integers(2, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    g = np.stack(np.meshgrid(np.arange(side), np.arange(side + 1)), -1).reshape(-1, 2).astype(float)
    return tb.TriangulatedLattice(g + rng.uniform(-0.15, 0.15, g.shape), n, length)


stiffness = st.floats(0.0, 100.0)
load = st.floats(-5.0, 5.0)


@st.composite
def scenes(draw, batched=None):
    """(model, q): a lattice, every term that applies with drawn coefficients
    (one load per scene when batched), a dtype and a state of the batch shape."""
    lat = draw(lattices())
    dtype = draw(st.sampled_from([F64, F32]))
    if batched is None:
        S = draw(st.one_of(st.none(), st.integers(1, 3)))
    else:  # False: no per-scene coefficient; an int: that many scenes
        S = None if batched is False else batched
    nx = draw(load) if S is None else torch.tensor(draw(st.lists(load, min_size=S, max_size=S)), dtype=F64)
    terms = [tb.Bending(draw(stiffness), draw(stiffness)), tb.Springs(draw(stiffness), k_diag=draw(stiffness)),
             tb.NonOverlap(draw(st.floats(0.0, 1.0)), draw(st.floats(0.0, 10.0)), signed=draw(st.booleans())),
             tb.AxialLoad(nx), tb.RotationLoad(draw(load))]
    terms.append(tb.PinchLoad(draw(load), draw(load)) if lat.kind == "cartesian" else tb.RadialPinchLoad(draw(load)))
    clamp = draw(st.sampled_from(["penalty", "joint", "none"]))
    boundary = [tb.Pinned(draw(stiffness), twist=draw(st.floats(-math.pi, math.pi)))]
    boundary += [tb.Clamped(draw(stiffness))] if clamp == "penalty" else [tb.ClampedJoint()] if clamp == "joint" else []
    model = tb.Model(lat, terms, boundary=boundary, dtype=dtype, skip_zero=draw(st.booleans()))
    batch = () if S is None else (S,)
    amplitude = draw(st.floats(0.0, 1.2))
    gen = torch.Generator().manual_seed(draw(st.integers(0, 2 ** 31)))
    q = ((torch.rand(batch + model.state_shape, generator=gen, dtype=F64) * 2 - 1) * amplitude).to(dtype)
    return model, q


# -- energy and gradient are finite wherever the inputs are ----------------------------------------
def _finite():
    @given(scene=scenes())
    def test(scene):
        model, q = scene
        e, g = model.energy_and_grad(q)
        assert e.shape == q.shape[:-3] and g.shape == q.shape and e.dtype == g.dtype == q.dtype
        assert torch.isfinite(e).all(), (e, model)
        assert torch.isfinite(g).all(), model
        parts = model.energies(q)
        assert all(torch.isfinite(v).all() for v in parts.values()), parts
        total = sum(parts.values())
        tol = 1e-4 if q.dtype == F32 else 1e-9
        assert torch.allclose(total.expand(e.shape), e, rtol=tol, atol=tol * (1 + float(total.abs().max())))
    return test


test_energy_and_gradient_finite, test_energy_and_gradient_finite_long = both_profiles(_finite)


# -- a batch equals a loop ---------------------------------------------------------------------------
def _batch_equals_loop():
    @given(scene=scenes(batched=3))
    def test(scene):
        model, q = scene
        e, g = model.energy_and_grad(q)
        tol = dict(rtol=2e-4, atol=2e-4) if q.dtype == F32 else dict(rtol=1e-10, atol=1e-10)
        for s in range(3):
            single = model.select(s)
            assert single.batch_size() is None
            es, gs = single.energy_and_grad(q[s])
            torch.testing.assert_close(e[s], es, **tol)
            torch.testing.assert_close(g[s], gs, **tol)
    return test


test_a_batch_equals_a_loop, test_a_batch_equals_a_loop_long = both_profiles(_batch_equals_loop)


def _multi_dim_batch_equals_loop():
    @given(scene=scenes(batched=False), shape=st.sampled_from([(2,), (1, 2), (2, 2), (3, 1, 2)]))
    def test(scene, shape):
        model, q0 = scene
        q = (q0.reshape((-1,) + model.state_shape)[:1] * torch.linspace(0.5, 1.5, math.prod(shape), dtype=q0.dtype)
             .reshape(-1, 1, 1, 1)).reshape(shape + model.state_shape)
        e = model.energy(q)
        assert e.shape == shape
        flat = q.reshape((-1,) + model.state_shape)
        tol = dict(rtol=2e-4, atol=2e-4) if q.dtype == F32 else dict(rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(e.reshape(-1), torch.stack([model.energy(x) for x in flat]), **tol)
    return test


test_any_batch_shape_equals_a_loop, test_any_batch_shape_equals_a_loop_long = both_profiles(
    _multi_dim_batch_equals_loop)


# -- every rejected input raises ValueError or TypeError naming the argument --------------------
not_a_count = st.one_of(st.integers(-5, 0), st.booleans(), st.floats(allow_nan=True), st.text(max_size=3), st.none())
not_a_length = st.one_of(st.floats(max_value=0.0), st.just(float("nan")), st.just(float("inf")), st.booleans(),
                         st.text(max_size=3), st.none(), st.just(np.bool_(True)))


def _refused(make, name):
    try:
        make()
    except (ValueError, TypeError) as exc:
        assert name in str(exc), (name, str(exc))
        return
    raise AssertionError(f"accepted a bad {name}")


def _bad_lattice_arguments():
    @given(which=st.sampled_from(["l", "m", "n", "length", "width", "height", "radius", "rings", "spacing"]),
           count=not_a_count, size=not_a_length)
    def test(which, count, size):
        good = dict(l=1, m=3, n=4, length=2.0)
        makers = {
            "l": (lambda: tb.CartesianLattice(**{**good, "l": count}), "l"),
            "m": (lambda: tb.AxisymmetricLattice(**{**good, "m": count if count is not None else 2}), "m"),
            "n": (lambda: tb.CartesianLattice(**{**good, "n": count if isinstance(count, int) and count > 0 and
                                                 not isinstance(count, bool) else count or 1}), "n"),
            "length": (lambda: tb.AxisymmetricLattice(**{**good, "length": size}), "length"),
            "width": (lambda: tb.CartesianLattice(**good, width=size), "width"),
            "height": (lambda: tb.CartesianLattice(**good, height=size), "height"),
            "radius": (lambda: tb.AxisymmetricLattice(**good, radius=size), "radius"),
            "rings": (lambda: tb.HexagonalLattice(count, 3, 1.0), "rings"),
            "spacing": (lambda: tb.HexagonalLattice(1, 3, 1.0, spacing=size), "spacing"),
        }
        make, name = makers[which]
        _refused(make, name)
    return test


test_bad_lattice_arguments_are_refused, test_bad_lattice_arguments_are_refused_long = both_profiles(
    _bad_lattice_arguments)


bad_coefficient = st.one_of(st.floats(max_value=-1e-300), st.just(float("nan")), st.just(float("inf")),
                            st.just(-float("inf")), st.booleans(), st.text(max_size=3), st.none(),
                            st.just(np.bool_(False)), st.just(torch.ones(2, 2)), st.just(torch.tensor([1.0, math.nan])))


def _bad_coefficients():
    @given(which=st.sampled_from(["b_int", "b_ext", "k", "k_diag", "c1", "c2", "c3", "c"]), value=bad_coefficient)
    def test(which, value):
        assume(not (which == "k_diag" and value is None))  # None: k_diag = k, the default
        makers = {"b_int": lambda v: tb.Bending(b_int=v), "b_ext": lambda v: tb.Bending(b_ext=v),
                  "k": lambda v: tb.Springs(k=v), "k_diag": lambda v: tb.Springs(1e-4, k_diag=v),
                  "c1": lambda v: tb.NonOverlap(c1=v, c2=1.0), "c2": lambda v: tb.NonOverlap(1e-3, c2=v),
                  "c3": lambda v: tb.Pinned(c3=v), "c": lambda v: tb.Containment(c=v, margin=0.0)}
        _refused(lambda: makers[which](value), which)
    return test


test_bad_coefficients_are_refused, test_bad_coefficients_are_refused_long = both_profiles(_bad_coefficients)


def _bad_loads():
    @given(which=st.sampled_from(["AxialLoad", "RadialPinchLoad", "RotationLoad", "twist"]),
           value=st.one_of(st.just(float("nan")), st.just(float("inf")), st.booleans(), st.text(max_size=3),
                           st.none(), st.just(torch.zeros(1, 3))))
    def test(which, value):
        if which == "twist":
            _refused(lambda: tb.Pinned(1.0, twist=value), "twist")
        else:
            _refused(lambda: getattr(tb, which)(value), "force")
    return test


test_bad_loads_are_refused, test_bad_loads_are_refused_long = both_profiles(_bad_loads)


def _overflowing_float32_coefficients():
    @given(value=st.floats(3.5e38, 1e300), which=st.sampled_from(["bending", "axial", "pinned"]))
    def test(value, which):
        lat = tb.CartesianLattice(1, 2, 4, 1.0)
        terms = {"bending": [tb.Bending(value)], "axial": [tb.Bending(), tb.AxialLoad(-value)],
                 "pinned": [tb.Bending()]}[which]
        boundary = [tb.Pinned(value)] if which == "pinned" else []
        _refused(lambda: tb.Model(lat, terms, boundary=boundary, dtype=F32), "overflows the model's dtype")
        tb.Model(lat, terms, boundary=boundary)  # float64: fine
    return test


test_overflowing_coefficients_are_refused, test_overflowing_coefficients_are_refused_long = both_profiles(
    _overflowing_float32_coefficients)


bad_state = st.sampled_from(["shape", "dtype", "int", "list", "batch", "5-D", "amplitude", "seed"])


def _bad_states():
    @given(kind=bad_state, S=st.integers(2, 4), extra=st.integers(1, 3), amp=not_a_length)
    def test(kind, S, extra, amp):
        lat = tb.AxisymmetricLattice(1, 3, 4, 1.0)
        model = tb.Model(lat, [tb.Bending(), tb.AxialLoad(torch.linspace(0, 1, S, dtype=F64))])
        good = model.initial_state(list(range(S)))
        if kind == "amplitude":
            assume(not (isinstance(amp, float) and amp == 0.0))
            _refused(lambda: model.initial_state(0, amplitude=amp), "amplitude")
            return
        if kind == "seed":
            _refused(lambda: model.initial_state(amp), "seed")
            return
        q = {"shape": good[..., :-1], "dtype": good.to(F32), "int": good.to(torch.int64), "list": good.tolist(),
             "batch": model.initial_state(list(range(S + extra))), "5-D": good.expand(extra, *good.shape)}[kind]
        for fn in (model.energy, model.energy_and_grad, model.energies):
            _refused(lambda: fn(q), "q")
    return test


test_bad_states_are_refused, test_bad_states_are_refused_long = both_profiles(_bad_states)
