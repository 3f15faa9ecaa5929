"""Differentiable equilibria (tb.implicit), critical-load sensitivities and tb.fit (issue 15).

Every derivative is checked against central finite differences of full
re-solves: SciPy L-BFGS-B, then Newton steps (tb.implicit.refine) to a
gradient RMS below 1e-13, so that the solve error (~1e-13 / λ_min) is far
below the difference's truncation error (h² ~ 1e-8 relative)."""
from __future__ import annotations

import copy
import math

import pytest
import torch

import torchbundle as tb
from torchbundle import implicit

f64 = torch.float64


def t(v, grad=True):
    return torch.tensor(v, dtype=f64, requires_grad=grad)


# A two-filament ribbon pulled apart at its faces (PinchLoad < 0: the springs
# in tension), both ends pinned: no bifurcation, a strict minimum at every load.
def ribbon(b, k, pull, n=4, c3=100.0):
    lat = tb.CartesianLattice(1, 2, n, 1.0, width=0.3)
    return tb.Model(lat, [tb.Bending(b, b), tb.Springs(k), tb.PinchLoad(pull)], tb.Pinned(c3))


def solve(model, q0=None, **kw):
    m = implicit.detached(model)
    S = m.batch_size()
    q0 = m.reference_state(() if S is None else (S,)) if q0 is None else q0
    res = tb.minimize(m, q0, method="scipy", gtol=1e-9)
    q, rms = implicit.refine(m, res.q, steps=4, gtol=1e-13, **kw)
    assert bool((rms < 1e-12).all())
    return q


def end_measure(model, q):
    x = model.positions(q)
    return (x[..., -1, 1:] ** 2).sum() + x[..., :, 2:4, 1].sum()


def fd(fun, v, h):
    return (fun(v + h) - fun(v - h)) / (2 * h)


# -- coefficients that carry gradients ------------------------------------------------
def test_coefficient_tensor_that_requires_grad_is_the_buffer():
    k = t(0.07)
    s = tb.Springs(k)
    assert s.k is k                                  # not a detached copy
    pull = t([-0.02, -0.04])
    m = ribbon(t(0.01), k, pull * 2)
    e = m.energy(m.initial_state([0, 1])).sum()
    gk, gp = torch.autograd.grad(e, [k, pull], retain_graph=True)  # pull * 2 is a node of the caller's graph
    assert gk.abs() > 0 and gp.abs().min() > 0
    sel = m.select(1)                                # a view of the caller's tensor, graph kept
    (g1,) = torch.autograd.grad(sel.term("pinch").force_y, pull)
    assert g1.tolist() == [0.0, 2.0]
    assert copy.deepcopy(m).term("springs").k is k   # copies share it
    m32 = copy.deepcopy(m).to(torch.float32)
    assert m32.term("springs").k.dtype == torch.float32 and m32.term("springs").k.requires_grad
    plain = implicit.detached(m)
    assert not any(b.requires_grad for b in plain.buffers()) and m.term("springs").k is k


def test_coefficient_tensor_that_requires_grad_is_still_validated():
    with pytest.raises(ValueError, match="k must be >= 0"):
        tb.Springs(t(-1.0))
    with pytest.raises(ValueError, match="b_int must be finite"):
        tb.Bending(t(float("nan")))
    with pytest.raises(ValueError, match="1-D tensor of one value per scene"):
        tb.AxialLoad(t([[1.0]]))


def test_lattice_geometry_is_not_differentiable_and_says_so():
    with pytest.raises(TypeError, match="length is a number of the lattice's geometry and is not differentiable"):
        tb.CartesianLattice(1, 1, 4, t(1.0))
    with pytest.raises(TypeError, match="radius is a number .* not differentiable"):
        tb.AxisymmetricLattice(1, 3, 4, 1.0, radius=t(1.0))


# -- the implicit backward ------------------------------------------------------------
def test_backward_matches_finite_differences_of_resolves():
    b, k, pull = t(0.01), t(0.05), t(-0.04)
    model = ribbon(b, k, pull, n=3)
    q = solve(model)
    f = end_measure(model, implicit.attach(model, q))
    grads = torch.autograd.grad(f, [b, k, pull])
    base = {"b": 0.01, "k": 0.05, "pull": -0.04}
    for (name, v), g in zip(base.items(), grads):
        def value(x, name=name):
            p = dict(base, **{name: x})
            m = ribbon(p["b"], p["k"], p["pull"], n=3)
            q1 = implicit.refine(m, q, steps=6, gtol=1e-13)[0]  # Newton from the neighbouring minimum
            return float(end_measure(m, q1))
        ref = fd(value, v, 1e-4 * abs(v))
        assert float(g) == pytest.approx(ref, rel=1e-6), name


def test_energy_gradient_is_the_partial_derivative():
    # dE(q*(θ), θ)/dθ = ∂E/∂θ at q* (the q-part vanishes): the implicit path must agree
    b, k = t(0.01), t(0.05)
    model = ribbon(b, k, -0.04)
    q = solve(model)
    total = torch.autograd.grad(model.energy(implicit.attach(model, q)), [b, k])
    partial = torch.autograd.grad(model.energy(q), [b, k])
    for a, c in zip(total, partial):
        assert float(a) == pytest.approx(float(c), rel=1e-9)


def test_batch_equals_loop():
    b = t(0.01)
    pull = t([-0.02, -0.05])
    model = ribbon(b, 0.05, pull)
    q = solve(model)
    f = end_measure(model, implicit.attach(model, q))
    gb, gp = torch.autograd.grad(f, [b, pull])
    gb_loop, gp_loop = 0.0, []
    for s in range(2):
        bs, ps = t(0.01), t(float(pull[s].detach()))
        m = ribbon(bs, 0.05, ps)
        a, c = torch.autograd.grad(end_measure(m, implicit.attach(m, q[s])), [bs, ps])
        gb_loop += float(a)
        gp_loop.append(float(c))
    assert float(gb) == pytest.approx(gb_loop, rel=1e-10)
    assert gp.tolist() == pytest.approx(gp_loop, rel=1e-10)


@pytest.mark.slow  # 9.5 s on a loaded 2-core machine (load ~7)
def test_cg_matches_dense_on_a_bundle():
    lat = tb.AxisymmetricLattice(2, 3, 4, 1.0)
    c1, npinch = t(1e-3), t(0.1)
    model = tb.Model(lat, [tb.Bending(0.01, 0.1), tb.Springs(0.07), tb.NonOverlap(c1, 4.0), tb.AxialLoad(0.1),
                           tb.RadialPinchLoad(npinch)], tb.Pinned(100.0))
    q = solve(model)
    out = []
    for method in ("dense", "cg"):
        qa = implicit.attach(model, q, method=method, certify=False)
        out.append(torch.autograd.grad(end_measure(model, qa), [c1, npinch]))
    for a, c in zip(*out):
        assert float(a) == pytest.approx(float(c), rel=1e-7)
    solver = implicit.HessianSolver(model, q, method="cg", certify=False)
    rhs = torch.randn(q.shape, dtype=f64, generator=torch.Generator().manual_seed(0))
    dense = implicit.HessianSolver(model, q, method="dense")
    assert torch.allclose(solver.solve(rhs), dense.solve(rhs), rtol=1e-7, atol=1e-9 * float(dense.solve(rhs).abs().max()))
    assert solver.cg_iterations < solver.N  # the block-Jacobi preconditioner works


@pytest.mark.slow  # 6.7 s on a loaded 2-core machine (load ~7)
def test_compiled_model_attaches_through_the_eager_energy():
    b = t(0.01)
    model = ribbon(b, 0.05, -0.04)
    q = solve(model)
    (ref,) = torch.autograd.grad(end_measure(model, implicit.attach(model, q)), [b])
    comp = tb.compile(ribbon(b, 0.05, -0.04))
    (got,) = torch.autograd.grad(end_measure(comp, implicit.attach(comp, q)), [b])
    assert float(got) == pytest.approx(float(ref), rel=1e-12)


# -- refusals ---------------------------------------------------------------------------
def test_saddle_is_refused():
    # the straight pinned column above its Euler load (~π² B / L²) is a saddle
    P = t(2 * math.pi ** 2)
    model = tb.Model(tb.CartesianLattice(1, 1, 8, 1.0), [tb.Bending(1.0, 1.0), tb.AxialLoad(P)], tb.Pinned(1e3))
    q = model.reference_state()
    with pytest.raises(tb.NotAMinimumError, match="Hessian is indefinite in scene.*saddle") as info:
        implicit.attach(model, q)
    assert float(info.value.min_eigenvalue[0]) < 0
    with pytest.raises(tb.NotAMinimumError, match="indefinite"):
        implicit.attach(model, q, method="cg")  # Lanczos certificate
    with pytest.raises(tb.NotAMinimumError, match="indefinite.*diagonal block"):
        implicit.HessianSolver(model, q, method="cg", certify=False)  # a filament's block is indefinite


def test_minimize_implicit_refuses_a_flat_direction_naming_the_function_that_projects():
    """minimize(implicit=True) told the user to "pass nullspace='project'",
    an argument minimize does not take (issue 23 item 16)."""
    P = t(1.2 * math.pi ** 2)
    model = tb.Model(tb.CartesianLattice(1, 1, 8, 1.0), [tb.Bending(1.0, 1.0), tb.AxialLoad(P)], tb.Pinned(1e3))
    with pytest.raises(tb.NotAMinimumError, match=r"singular.*pass nullspace='project' \(dense only\) to "
                       r"tb\.implicit\.attach, .*tb\.minimize\(implicit=True\) does not take it: minimize without "
                       r"implicit=True, then tb\.implicit\.attach\(model, res\.q, nullspace='project'\)$"):
        tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-10, implicit=True)
    res = tb.minimize(model, model.initial_state(0), method="newton", gtol=1e-10)  # the advice works
    assert implicit.attach(model, res.q, nullspace="project").requires_grad


@pytest.mark.slow  # 4.6 s on a loaded 2-core machine (load ~7)
def test_buckled_filament_is_singular_unless_projected():
    # a buckled single filament turns freely about its axis: H is singular there
    L, B = 1.0, t(1.0)
    P = t(1.2 * math.pi ** 2)
    model = tb.Model(tb.CartesianLattice(1, 1, 8, L), [tb.Bending(B, B), tb.AxialLoad(P)], tb.Pinned(1e3))
    q = solve(model, model.initial_state(0), nullspace="project")
    with pytest.raises(tb.NotAMinimumError, match="singular.*turns freely"):
        implicit.attach(model, q)
    qa = implicit.attach(model, q, nullspace="project")
    short = lambda m, qq: L - m.positions(qq)[0, -1, 0]  # noqa: E731
    (gP,) = torch.autograd.grad(short(model, qa), [P])

    def value(p):
        m = tb.Model(tb.CartesianLattice(1, 1, 8, L), [tb.Bending(1.0, 1.0), tb.AxialLoad(p)], tb.Pinned(1e3))
        return float(short(m, solve(m, q, nullspace="project")))
    assert float(gP) == pytest.approx(fd(value, float(P.detach()), 1e-4 * float(P.detach())), rel=1e-5)
    # a quantity that changes along the flat direction has no derivative: refused
    with pytest.raises(tb.NotAMinimumError, match="not invariant under the symmetry"):
        torch.autograd.grad(model.positions(qa)[0, 4, 1], [P])


def test_bad_input_is_refused_with_the_argument_named():
    model = ribbon(t(0.01), 0.05, -0.04)
    with pytest.raises(ValueError, match="q_star is not an equilibrium: its gradient RMS"):
        implicit.attach(model, model.initial_state(0))
    with pytest.raises(TypeError, match="model must be a torchbundle Model"):
        implicit.attach("model", model.reference_state())
    with pytest.raises(TypeError, match="q must be a torch.Tensor"):
        implicit.attach(model, [0.0])
    q = model.reference_state()
    with pytest.raises(ValueError, match="method must be one of"):
        implicit.attach(model, q, method="lu", max_grad_rms=None)
    with pytest.raises(ValueError, match="max_grad_rms must be a positive number"):
        implicit.attach(model, q, max_grad_rms=-1.0)
    with pytest.raises(ValueError, match="nullspace must be 'refuse' or 'project'"):
        implicit.attach(model, q, nullspace="ignore", max_grad_rms=None)
    with pytest.raises(ValueError, match="nullspace='project' needs method='dense'"):
        implicit.attach(model, q, nullspace="project", method="cg", max_grad_rms=None)
    with pytest.raises(TypeError, match=r"params\[0\] must be a tensor with requires_grad=True"):
        implicit.jacobian(model, q, [0.01])
    with pytest.raises(ValueError, match="steps must be an integer >= 0"):
        implicit.refine(model, q, steps=-1)
    plain = ribbon(0.01, 0.05, -0.04)
    assert not implicit.attach(plain, solve(plain)).requires_grad  # nothing to differentiate


def test_jacobian_matches_the_backward():
    b, k = t(0.01), t(0.05)
    model = ribbon(b, k, -0.04)
    q = solve(model)
    dq_b, dq_k = implicit.jacobian(model, q, [b, k])
    w = torch.randn(q.shape, dtype=f64, generator=torch.Generator().manual_seed(1))
    gb, gk = torch.autograd.grad((implicit.attach(model, q) * w).sum(), [b, k])
    assert float((dq_b * w).sum()) == pytest.approx(float(gb), rel=1e-10)
    assert float((dq_k * w).sum()) == pytest.approx(float(gk), rel=1e-10)


# -- critical loads ---------------------------------------------------------------------
@pytest.mark.slow  # 6.5 s on a loaded 2-core machine (load ~7)
def test_critical_load_gradient_is_pi_squared_over_length_squared():
    n, L, c3 = 16, 1.3, 1e4  # a stiffer pin makes the finite difference noisy (eigenvalues to ~c3·eps)
    B = t(0.7)

    def builder(b):
        return lambda P: tb.Model(tb.CartesianLattice(1, 1, n, L), [tb.Bending(b, b), tb.AxialLoad(P)],
                                  tb.Pinned(c3))
    pc = tb.stability.critical_load(builder(B), 1.0, 8.0, rtol=1e-12, grad=True)
    (g,) = torch.autograd.grad(pc, [B])
    h = 1e-3
    ref = (tb.stability.critical_load(builder(0.7 + h), 1.0, 8.0, rtol=1e-12)
           - tb.stability.critical_load(builder(0.7 - h), 1.0, 8.0, rtol=1e-12)) / (2 * h)
    assert float(g) == pytest.approx(ref, rel=1e-8)
    # the continuum's dP_cr/dB = π²/L², to the discretisation's accuracy (O(1/n²): 0.14% at n = 24)
    assert float(g) == pytest.approx(math.pi ** 2 / L ** 2, rel=5e-3)
    with pytest.raises(ValueError, match="does not depend on the load as build passes it on"):
        tb.stability.critical_load(lambda P: builder(B)(float(P)), 1.0, 8.0, grad=True)


# -- fitting ----------------------------------------------------------------------------
@pytest.mark.slow  # 13.7 s on a loaded 2-core machine (load ~7)
def test_fit_recovers_a_noiseless_problem():
    pulls = -torch.tensor([0.02, 0.05], dtype=f64)

    def build(p):
        return ribbon(p["b"], p["k"], pulls, n=3)
    truth = ribbon(0.01, 0.05, pulls, n=3)
    target = truth.positions(solve(truth)).detach()
    res = tb.fit(build, target, {"b": 0.02, "k": 0.1}, {"b": (1e-3, 0.1), "k": (1e-3, 1.0)}, gtol=1e-12)
    assert res.params["b"] == pytest.approx(0.01, rel=1e-6)
    assert res.params["k"] == pytest.approx(0.05, rel=1e-6)
    assert res.stderr["b"] < 1e-8 and res.misfit < 1e-16
    assert res.history[0]["params"] == {"b": 0.02, "k": 0.1} and len(res.history) == res.evaluations
    assert res.jacobian.shape == (target.numel(), 2)


def test_fit_bad_input():
    target = torch.zeros(3)
    build = lambda p: ribbon(p["b"], 0.05, -0.04)  # noqa: E731
    with pytest.raises(TypeError, match="params0 must be a non-empty dict"):
        tb.fit(build, target, {})
    with pytest.raises(ValueError, match=r"bounds: unknown parameter\(s\) \['c'\]"):
        tb.fit(build, target, {"b": 0.01}, {"c": (0, 1)})
    with pytest.raises(ValueError, match=r"params0\['b'\] = 0.5 is outside its bounds"):
        tb.fit(build, target, {"b": 0.5}, {"b": (0.0, 0.1)})
    with pytest.raises(ValueError, match=r"observations\[0\]: a dict needs 'target'"):
        tb.fit(build, [{"values": target}], {"b": 0.01})
    with pytest.raises(ValueError, match="residual_variance must be 'estimate' or a positive number"):
        tb.fit(build, target, {"b": 0.01}, residual_variance=-1)
    with pytest.raises(ValueError, match="first_step must be a positive number"):
        tb.fit(build, target, {"b": 0.01}, first_step=0)
    with pytest.raises(ValueError, match=r"log: params0\['b'\] = -0.01 must be > 0"):
        tb.fit(build, target, {"b": -0.01}, log=True)
    with pytest.raises(ValueError, match=r"observations\[0\]: the measure has shape"):
        tb.fit(build, target, {"b": 0.01})


@pytest.mark.slow
def test_recover_material_job_tiny(tmp_path):
    import json

    from hydra import compose, initialize_config_dir

    from torchbundle.app import cli

    with initialize_config_dir(config_dir=str(cli.CONF_DIR), version_base=None):
        cfg = compose(config_name="config", overrides=[
            "experiment=fit/recover_material", f"outdir={tmp_path}", "params.l=1", "params.m=3", "params.n=3",
            "params.length=2.0", "params.loads=[[0.0,0.05],[0.0,0.1]]", "params.noise=0.0",
            "params.truth={b_int: 0.01, b_ext: 0.1, k: 0.07}"])
    s = cli.run(cfg)
    rec = json.loads((tmp_path / "recover_material.json").read_text())
    assert rec["fitted"].keys() == {"b_int", "b_ext", "k"} and s["success"] in (True, False)
    # noiseless, one ring: b_int never enters (every filament is the sheath), the others are recovered
    assert abs(rec["rel_error"]["b_ext"]) < 1e-5 and abs(rec["rel_error"]["k"]) < 1e-5
    assert rec["stderr"]["b_int"] == float("inf") and rec["fitted"]["b_int"] == 0.02  # not determined: left
    assert (tmp_path / "recover_material.png").stat().st_size > 1000
    with pytest.raises(ValueError, match=r"params: unknown key\(s\) \['bogus'\]"):
        from torchbundle.fit import recover_material
        recover_material(None, bogus=1)
