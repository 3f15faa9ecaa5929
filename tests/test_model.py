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
