"""The fast paths equal the reference paths: row-gather springs and tetrahedra
against the flat per-node layouts, the batched solver (sub-batch evaluation,
shared ring) against sequential solves, and a compiled model against eager."""
import copy

import numpy as np
import pytest
import torch

import torchbundle as tb
from torchbundle.solvers.batched import _two_loop, batched_lbfgs, scenes
from torchbundle.energy.non_overlap import corner_volumes, signed_volumes, tetrahedron_layout
from torchbundle.energy.springs import spring_strain_sq


def lattices():
    rng = np.random.default_rng(0)
    return [tb.CartesianLattice(3, 4, 5, 2.0, width=1.0, height=0.8), tb.AxisymmetricLattice(2, 5, 4, 2.0),
            tb.TriangulatedLattice(rng.uniform(-1, 1, (8, 2)), 3, 1.5), tb.HexagonalLattice(1, 4, 3.0)]


def every_term(lat):
    terms = [tb.Bending(0.3, 2.0), tb.Springs(0.7, k_diag=0.4), tb.NonOverlap(0.05, 1.3), tb.AxialLoad(0.6),
             tb.RotationLoad(0.2)]
    terms.append(tb.PinchLoad(0.4, 0.25) if lat.kind == "cartesian" else tb.RadialPinchLoad(0.35))
    return terms, [tb.Pinned(3.0, twist=0.3), tb.Clamped(2.0), tb.ClampedJoint()]


def random_state(shape, seed, scale=0.3, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(shape, generator=g, dtype=torch.float64) * 2 - 1) * scale).to(dtype)


@pytest.mark.parametrize("lat", lattices(), ids=lambda l: l.kind + str(l.num_filaments))
def test_row_gather_volumes_equal_flat_layout(lat):
    model = tb.Model(lat, [tb.NonOverlap(0.05, 1.3)])
    q = random_state((2,) + model.state_shape, 1)  # a batch of two states
    geom = model.geometry(q)
    fast = (corner_volumes(geom.xc_before, geom.xc, lat.cells) / 6).movedim(-3, -1).flatten(-3)
    flat = signed_volumes(geom.x.flatten(-3, -2), tetrahedron_layout(lat.cells, lat.n))
    assert fast.shape == flat.shape == (2, lat.cells.shape[0] * lat.n * (4 if lat.cell_size == 4 else 3))
    torch.testing.assert_close(fast, flat, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("lat", lattices(), ids=lambda l: l.kind + str(l.num_filaments))
def test_row_gather_springs_equal_flat_layout(lat):
    term = tb.Springs(0.7, k_diag=0.4)
    model = tb.Model(lat, [term], scaling="thesis")  # the thesis's spring layout
    q = random_state((3,) + model.state_shape, 2)
    x = model.positions(q).flatten(-3, -2)
    flat = 0.5 * (0.7 * spring_strain_sq(x, term.straight, term.d0_straight).sum(-1)
                  + 0.4 * spring_strain_sq(x, term.diagonal, term.d0_diagonal).sum(-1))
    torch.testing.assert_close(model.energies(q)["springs"], flat, rtol=1e-13, atol=1e-15)


def test_batched_energy_equals_scene_by_scene():
    """Batch dimensions through the fast paths: each scene as if alone."""
    lat = tb.AxisymmetricLattice(2, 4, 5, 3.0)
    terms, bcs = every_term(lat)
    model = tb.Model(lat, terms, boundary=bcs)
    q = random_state((4,) + model.state_shape, 3)
    e, g = model.energy_and_grad(q)
    for s in range(4):
        es, gs = model.energy_and_grad(q[s])
        torch.testing.assert_close(e[s], es, rtol=1e-14, atol=0)
        torch.testing.assert_close(g[s], gs, rtol=1e-13, atol=1e-14)


def small_batch(S=3):
    lat = tb.AxisymmetricLattice(2, 4, 8, 6.0)
    loads = torch.linspace(0.1, 0.3, S, dtype=torch.float64)
    # the scene these solver checks were measured on: the thesis's per-node form and cut
    model = tb.Model(lat, [tb.Bending(1.0, 10.0), tb.Springs(0.01), tb.NonOverlap(1e-3, 1.0, cut="thesis"),
                           tb.AxialLoad(loads), tb.RadialPinchLoad(0.05)],
                     boundary=[tb.Clamped(100.0), tb.Pinned(100.0)], scaling="thesis")
    return model, model.initial_state(list(range(S)))


def test_batched_and_sequential_solves_reach_the_same_minima():
    model, q0 = small_batch(2)
    res = tb.minimize(model, q0, method="batched", gtol=1e-6)
    assert bool(res.converged.all()), res.message
    for s in range(q0.shape[0]):
        one = tb.minimize(model.select(s), q0[s], method="lbfgs", gtol=1e-6)
        assert bool(one.converged)
        assert float(res.energy[s]) == pytest.approx(float(one.energy), rel=1e-9, abs=1e-12)
        dx = (model.positions(res.q[s]) - model.select(s).positions(one.q)).abs().max()
        assert float(dx) < 1e-4


def test_subbatch_evaluation_gives_the_same_solve():
    """Evaluating only the pending scenes changes nothing but the cost."""
    model, q0 = small_batch()
    a = batched_lbfgs(model, q0, gtol=1e-7, subset=True)
    b = batched_lbfgs(model, q0, gtol=1e-7, subset=False)
    assert a.iterations.tolist() == b.iterations.tolist()
    torch.testing.assert_close(a.q, b.q, rtol=0, atol=1e-9)
    assert a.evaluations == b.evaluations


@pytest.mark.parametrize("S, chunk", [(3, 2), (6, 6)])
def test_chunked_evaluation_gives_the_same_solve(S, chunk, monkeypatch):
    """Chunks of a fixed size (the compiled path; here eager), with the scenes
    left over evaluated one by one (3 scenes in chunks of 2: 2 + 1) or as a
    padded chunk (5 of 6 pending in chunks of 6: 5 + a repeat), change
    nothing but the cost."""
    import torchbundle.solvers.batched as batched

    model, q0 = small_batch(S)
    a = batched_lbfgs(model, q0, gtol=1e-7, subset=True)
    sizes = []
    plan = batched.chunk_plan
    monkeypatch.setattr(batched, "chunk_plan", lambda P, c: sizes.append(P) or plan(P, c))
    b = batched_lbfgs(model, q0, gtol=1e-7, chunk=chunk)
    # both ways of evaluating what is left over were used
    assert any(P % chunk and 4 * (P % chunk) > 3 * chunk for P in sizes) == (chunk == 6)
    assert any(P % chunk and 4 * (P % chunk) <= 3 * chunk for P in sizes)
    assert a.iterations.tolist() == b.iterations.tolist()
    torch.testing.assert_close(a.q, b.q, rtol=0, atol=1e-9)
    loads = torch.linspace(0.1, 0.3, S, dtype=torch.float64).tolist()
    assert [float(v) for v in model.term("axial").force] == pytest.approx(loads)  # restored


def test_chunk_plan_pads_only_a_nearly_full_last_chunk():
    from torchbundle.solvers.batched import chunk_plan

    assert chunk_plan(16, 8) == [(0, 8), (8, 8)]
    assert chunk_plan(1, 8) == [(0, 1)]  # the last running scene pays for one, not eight
    assert chunk_plan(14, 8) == [(0, 8)] + [(j, 1) for j in range(8, 14)]
    assert chunk_plan(15, 8) == [(0, 8), (8, 8)]  # 7 left: one chunk padded by a repeat
    assert chunk_plan(3, 2) == [(0, 2), (2, 1)]
    assert chunk_plan(3, 4) == [(0, 1), (1, 1), (2, 1)]
    for P in range(1, 30):
        plan = chunk_plan(P, 8)
        covered = [i for j, size in plan for i in range(j, j + size)]
        assert covered[:P] == list(range(P)) and all(size in (1, 8) for _, size in plan)


def test_chunk_rejects_bad_input():
    model, q0 = small_batch()
    with pytest.raises(ValueError, match="chunk must be a non-negative integer"):
        batched_lbfgs(model, q0, chunk=-1)
    with pytest.raises(ValueError, match="chunk needs subset evaluation"):
        batched_lbfgs(model, q0, chunk=2, subset=False)


def test_scenes_slices_and_restores_coefficients():
    model, _ = small_batch(4)
    axial = model.term("axial")
    before = axial.force.clone()
    with scenes(model, torch.tensor([3, 1]), 4):
        torch.testing.assert_close(axial.force, before[[3, 1]])
        assert model.term("radial_pinch").force.ndim == 0  # scalars untouched
    torch.testing.assert_close(axial.force, before)
    with pytest.raises(RuntimeError, match="boom"):
        with scenes(model, torch.tensor([0]), 4):
            raise RuntimeError("boom")
    torch.testing.assert_close(axial.force, before)


def test_two_loop_without_pairs_is_scaled_steepest_descent():
    g = torch.randn(3, 7, dtype=torch.float64)
    Sh = torch.randn(4, 3, 7, dtype=torch.float64)  # stale pairs, all marked empty
    d = _two_loop(g, Sh, torch.randn_like(Sh), torch.zeros(4, 3, dtype=torch.float64), 2,
                  torch.tensor([1.0, 0.5, 2.0], dtype=torch.float64))
    torch.testing.assert_close(d, -torch.tensor([1.0, 0.5, 2.0], dtype=torch.float64)[:, None] * g)


def test_two_loop_matches_dense_bfgs_inverse():
    """With every pair valid, the recursion is the BFGS inverse-Hessian update."""
    torch.manual_seed(0)
    N, m = 5, 3
    A = torch.randn(N, N, dtype=torch.float64)
    A = A @ A.T + N * torch.eye(N, dtype=torch.float64)
    s_list = [torch.randn(N, dtype=torch.float64) for _ in range(m)]
    y_list = [A @ s for s in s_list]
    gamma = float(s_list[-1] @ y_list[-1] / (y_list[-1] @ y_list[-1]))
    H = gamma * torch.eye(N, dtype=torch.float64)
    for s, y in zip(s_list, y_list):
        r = 1 / (s @ y)
        V = torch.eye(N, dtype=torch.float64) - r * torch.outer(y, s)
        H = V.T @ H @ V + r * torch.outer(s, s)
    g = torch.randn(N, dtype=torch.float64)
    Sh = torch.stack(s_list)[:, None]
    Yh = torch.stack(y_list)[:, None]
    rho = torch.stack([1 / (s @ y) for s, y in zip(s_list, y_list)])[:, None]
    d = _two_loop(g[None], Sh, Yh, rho, 0, torch.tensor([gamma], dtype=torch.float64))  # ptr 0: newest at m-1
    torch.testing.assert_close(d[0], -H @ g, rtol=1e-12, atol=1e-12)


def test_compile_rejects_bad_input():
    with pytest.raises(TypeError, match="model must be a torchbundle Model"):
        tb.compile(torch.nn.Linear(2, 2))
    model, _ = small_batch()
    with pytest.raises(TypeError, match="dynamic"):
        tb.compile(model, dynamic="yes")
    with pytest.raises(TypeError, match="fullgraph"):
        tb.compile(model, fullgraph=1)
    with pytest.raises(TypeError, match="cpp_wrapper must be None, True or False"):
        tb.compile(model, cpp_wrapper="on")
    with pytest.raises(TypeError, match="model must be a torchbundle Model"):
        tb.uncompile("model")


def test_compile_and_uncompile_are_flags_on_the_model():
    model, _ = small_batch()
    assert tb.compile(model) is model and tb.is_compiled(model)
    assert model._compiled.options["options"] == {"cpp_wrapper": True}  # the default on the CPU
    assert "options" not in tb.compile(model, cpp_wrapper=False)._compiled.options
    assert tb.is_compiled(copy.deepcopy(model))
    assert tb.uncompile(model) is model and not tb.is_compiled(model)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cartesian", "axisymmetric"])
def test_compiled_energies_and_gradients_equal_eager(kind):
    lat = lattices()[0 if kind == "cartesian" else 1]
    terms, bcs = every_term(lat)
    eager = tb.Model(lat, terms, boundary=bcs)
    compiled = tb.compile(copy.deepcopy(eager))
    for seed in range(2):
        q = random_state(eager.state_shape, seed)
        e0, g0 = eager.energy_and_grad(q)
        e1, g1 = compiled.energy_and_grad(q)
        assert abs(float(e1 - e0)) <= 1e-12 * abs(float(e0))
        assert float((g1 - g0).abs().max()) <= 1e-12 * float(g0.abs().max())
    # a copy (Model.select, batched scenes) compiles its own graph, for its own buffers
    twin = copy.deepcopy(compiled)
    twin.term("axial").force.fill_(0.1)
    e2, _ = twin.energy_and_grad(q)
    eager.term("axial").force.fill_(0.1)
    assert float(e2) == pytest.approx(float(eager.energy(q)), rel=1e-12)
    # Hessian-vector products stay eager (no double backward through compiled graphs)
    x = q.numpy().ravel()
    hv = tb.scipy_hessp(compiled, q.shape)(x, np.ones_like(x))
    assert np.isfinite(hv).all()


@pytest.mark.slow  # ~100 s: several inductor compiles
def test_compiled_graph_follows_coefficients_settings_and_terms():
    """tb.compile's traced graph takes the model's buffers as inputs at every
    call: a coefficient changed in place or replaced needs no retrace and is
    seen; a non-tensor setting changed, or a term replaced, retraces; a copy
    (Model.select) and a new model of the same structure reuse the graphs."""
    lat = tb.AxisymmetricLattice(2, 4, 6, 6.0)

    def build():
        return tb.Model(lat, [tb.Bending(1.0, 10.0), tb.NonOverlap(1e-3, 1.0), tb.AxialLoad(0.3)],
                        boundary=tb.Pinned(100.0))

    eager = build()
    compiled = tb.compile(build(), cpp_wrapper=False)
    q = random_state(eager.state_shape, 0) * 8
    graphs = compiled._compiled.graphs
    start = len(graphs)

    def agree(model=compiled, reference=eager):
        e0, g0 = reference.energy_and_grad(q)
        e1, g1 = model.energy_and_grad(q)
        assert abs(float(e1 - e0)) <= 1e-12 * abs(float(e0))
        assert float((g1 - g0).abs().max()) <= 1e-12 * float(g0.abs().max())
        return float(e0)

    agree()
    traced = len(graphs) - start  # 1, or 0 if an earlier test traced this structure
    for m in (eager, compiled):
        m.term("axial").force.fill_(0.7)
    agree()
    for m in (eager, compiled):
        m.term("axial").force = torch.tensor(0.2, dtype=torch.float64)
    e_signed = agree()
    assert len(graphs) - start == traced
    for m in (eager, compiled):
        m.term("non_overlap").signed = False
    assert agree() != e_signed  # some tetrahedra are inverted at this amplitude
    assert len(graphs) - start == traced + 1
    for m in (eager, compiled):
        b = tb.Bending(2.0, 5.0).to(torch.float64)
        b.set_scaling(m.scaling)  # as Model sets it on its own terms (a setting: part of the structure)
        m.terms[0] = b
    agree()  # the same structure as before the setting changed: its graph again
    assert len(graphs) - start == traced + 1
    twin = copy.deepcopy(compiled)
    twin.term("axial").force.fill_(0.4)
    eager.term("axial").force.fill_(0.4)
    agree(twin)
    other, other_eager = tb.compile(build(), cpp_wrapper=False), build()
    agree(other, other_eager)
    assert len(graphs) - start == traced + 1  # no new graph for the copy or the new model


def test_compile_names_a_term_that_branches_on_values():
    class Branchy(tb.EnergyTerm):
        name = "branchy"

        def energy(self, geom):
            y = geom.xc[..., 1, :, :]
            return (y ** 2).sum((-1, -2)) if bool(y.sum() > 0) else y.sum((-1, -2))

    model = tb.compile(tb.Model(tb.CartesianLattice(1, 1, 6, 1.0), [tb.Bending(), Branchy()]), cpp_wrapper=False)
    with pytest.raises(RuntimeError, match=r"tb.compile could not trace this model's energy \(Bending, Branchy\) "
                                           r"as one graph: a term probably branches on a tensor's value"):
        model.energy_and_grad(model.initial_state(0))
    # what the message suggests: dynamo compiles it in pieces
    eager = tb.Model(tb.CartesianLattice(1, 1, 6, 1.0), [tb.Bending(), Branchy()])
    pieces = tb.compile(copy.deepcopy(eager), fullgraph=False, cpp_wrapper=False)
    q = eager.initial_state(0)
    torch.testing.assert_close(pieces.energy_and_grad(q), eager.energy_and_grad(q), rtol=1e-12, atol=1e-14)


def test_compile_serves_a_term_with_a_plain_tensor_attribute_through_dynamo():
    """A term holding a tensor that is not a registered buffer cannot be a
    graph input; that graph is left to torch.compile, which gives the same
    values."""
    class Tilted(tb.EnergyTerm):
        name = "tilted"

        def __init__(self):
            super().__init__()
            self.__dict__["direction"] = torch.tensor([0.0, 0.6, 0.8], dtype=torch.float64)  # not a buffer

        def energy(self, geom):
            return (geom.xc[..., :, :, -1] * self.direction[:, None]).sum((-1, -2))

    eager = tb.Model(tb.CartesianLattice(1, 2, 6, 1.0), [tb.Bending(), Tilted()])
    compiled = tb.compile(copy.deepcopy(eager), cpp_wrapper=False)
    q = eager.initial_state(1)
    torch.testing.assert_close(compiled.energy_and_grad(q), eager.energy_and_grad(q), rtol=1e-12, atol=1e-14)
    assert compiled._compiled.gv is not None  # the torch.compile'd function served it


@pytest.mark.slow
def test_compiled_batched_solve_equals_eager_batched_solve():
    """A compiled model with per-scene (S,) coefficients, as the sweep uses it:
    the batch's energies and gradients equal eager to 1e-12, and the batched
    L-BFGS (whole batch each step when compiled) reaches the same minima."""
    model, q0 = small_batch(3)
    compiled = tb.compile(copy.deepcopy(model))
    e0, g0 = model.energy_and_grad(q0)
    e1, g1 = compiled.energy_and_grad(q0)
    assert e1.shape == (3,)
    assert float((e1 - e0).abs().max()) <= 1e-12 * float(e0.abs().max())
    assert float((g1 - g0).abs().max()) <= 1e-12 * float(g0.abs().max())
    a = tb.minimize(model, q0, method="batched", gtol=1e-6)
    b = tb.minimize(compiled, q0, method="batched", gtol=1e-6)
    assert bool(a.converged.all()) and bool(b.converged.all()), (a.message, b.message)
    torch.testing.assert_close(b.energy, a.energy, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_many_compiled_models_in_one_process():
    """Ten compiled models of ten sizes, float64 and float32, alive in one
    process, each agreeing with eager. They all compile torch.func's same
    wrapper function, whose dynamo cache holds 8 graphs by default: the ninth
    size failed (as the benchmark run did, after the eval, batched and peer
    models) before tb.compile raised the limit."""
    alive = []  # every model stays alive, as in a benchmark comparing them
    for i in range(10):
        dtype = torch.float64 if i % 2 == 0 else torch.float32
        lat = tb.CartesianLattice(1, 1, 3 + i, 1.0)  # a new shape each time
        model = tb.compile(tb.Model(lat, [tb.Bending(1.0 + i), tb.AxialLoad(0.1)], boundary=tb.Pinned(10.0),
                                    dtype=dtype), cpp_wrapper=False)
        alive.append(model)
        q = model.initial_state(i)
        e, g = model.energy_and_grad(q)
        e0, g0 = tb.uncompile(copy.deepcopy(model)).energy_and_grad(q)
        torch.testing.assert_close(e, e0)
        torch.testing.assert_close(g, g0)
