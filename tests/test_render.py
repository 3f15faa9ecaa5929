"""Renders, the ParaView file and the off-screen detection (torchbundle/render.py)."""
import math

import numpy as np
import pytest
import torch

import torchbundle as tb
from torchbundle import render

pv = pytest.importorskip("pyvista")


@pytest.fixture(scope="module")
def bent():
    """An axisymmetric 2x6 bundle whose filaments bend in a planar arc of
    turning angle ψ = 0.1 per joint (θ_k = k ψ)."""
    lat = tb.AxisymmetricLattice(2, 6, 10, 5.0)
    model = tb.Model(lat, [tb.Bending(1.0, 10.0)])
    psi = 0.1
    q = torch.zeros(model.state_shape, dtype=torch.float64)
    q[0] = psi * torch.arange(lat.n, dtype=torch.float64)
    return model, q, psi


def test_curvature_of_a_circular_arc(bent):
    model, q, psi = bent
    f = render.point_fields(model, q)
    r = model.lattice.r
    kappa = f["curvature"]
    assert kappa.shape == (model.lattice.num_filaments, model.lattice.n + 1)
    # κ = (2/r) tan(ψ/2) at every joint: the discrete circle's curvature, → ψ/r.
    np.testing.assert_allclose(kappa[:, 1:-1], 2 / r * math.tan(psi / 2), rtol=1e-12)
    assert (kappa[:, [0, -1]] == 0).all()
    # The bending energy is Σ (2B/r) tan²(ψ/2) = Σ (B r / 2) κ², docs/model.md §3.
    e = model.energy(q)
    b = torch.where(model.lattice.stiff, 10.0, 1.0).numpy()
    np.testing.assert_allclose(float(e), (b[:, None] * r / 2 * kappa[:, 1:-1] ** 2).sum(), rtol=1e-12)


def test_displacement_fields(bent):
    model, q, _ = bent
    zero = render.point_fields(model, torch.zeros_like(q))
    for k in ("curvature", "displacement", "radial_displacement"):
        assert np.abs(zero[k]).max() < 1e-15, k
    np.testing.assert_allclose(zero["x"][0], np.linspace(0, model.lattice.length, model.lattice.n + 1),
                               atol=1e-12)
    f = render.point_fields(model, q)
    x = model.positions(q)
    ref = model.lattice.reference_positions()
    np.testing.assert_allclose(f["displacement"], torch.linalg.vector_norm(x - ref, dim=-1).numpy(), rtol=1e-12)
    assert f["displacement"][:, 0].max() == 0 and f["displacement"][:, -1].min() > 0
    with pytest.raises(ValueError, match=r"q must be one state \(2, F, n\)"):
        render.point_fields(model, q[None])


def test_vtm_round_trip(bent, tmp_path):
    model, q, _ = bent
    path = render.write_vtm(tmp_path / "bundle.vtm", model, q)
    mb = pv.read(path)
    F = model.lattice.num_filaments
    assert isinstance(mb, pv.MultiBlock) and mb.n_blocks == F
    x = model.positions(q).numpy()
    fields = render.point_fields(model, q)
    for f in (0, F - 1):
        block = mb[f"filament_{f}"]
        np.testing.assert_allclose(block.points, x[f], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(block.point_data["curvature"], fields["curvature"][f], rtol=1e-6)
        assert block.n_lines == 1 and int(block.field_data["stiff"][0]) == int(model.lattice.stiff[f])
    # Rewriting replaces the pieces and leaves no temporary folder behind.
    render.write_vtm(tmp_path / "bundle.vtm", model, q)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle", "bundle.vtm"]
    with pytest.raises(ValueError, match="must end in .vtm"):
        render.write_vtm(tmp_path / "bundle.vtk", model, q)


def _pixels(path):
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def _grey(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    spread = np.maximum(np.maximum(r, g), b) - np.minimum(np.minimum(r, g), b)
    return (spread < 8) & (r < 235) & (r > 60)


def _colourful(img):
    return (img.max(-1) - img.min(-1)) > 40  # viridis colours of the interior filaments


def _panels(img):
    """The two view panels and the colour bar of a figure, found as the
    column runs that hold colour: (side, end, bar), each an image slice."""
    cols = _colourful(img).any(0)
    runs, start = [], None
    for i, c in enumerate(np.append(cols, False)):
        if c and start is None:
            start = i
        elif not c and start is not None:
            runs.append((start, i))
            start = None
    runs = [r for r in runs if r[1] - r[0] > 8]
    assert len(runs) == 3, runs  # side view, end view, colour bar
    return [img[:, a:b] for a, b in runs]


def test_render_writes_one_figure_with_both_views_and_one_colour_bar(bent, tmp_path):
    model, q, _ = bent
    paths = render.render_views(model, q, tmp_path, size=(900, 400), name="bent", label="arc")
    assert list(paths) == ["png"] and paths["png"] == tmp_path / "bundle.png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bundle.png"]
    img = _pixels(paths["png"])
    assert img.shape[1] <= 900 and img.shape[0] <= 400 and img.shape[2] == 3
    side, end, bar = _panels(img)
    for view in (side, end):
        drawn = np.abs(view - 255).sum(-1) > 30
        assert drawn.mean() > 0.05  # the camera is fitted: the bundle fills its panel
        assert view[drawn].std() > 10  # shading and the colour map, not a flat fill
    # The stiff sheath is a light grey outline in both views.
    assert _grey(side).mean() > 0.005 and _grey(end).mean() > 0.005
    # One colour bar: a column whose colour runs through the map from top to bottom.
    column = bar[:, bar.shape[1] // 2][_colourful(bar[:, bar.shape[1] // 2][:, None])[:, 0]]
    assert len(column) > 0.4 * img.shape[0] and np.abs(np.diff(column, axis=0)).sum(-1).max() < 60


@pytest.mark.slow
def test_sheath_can_be_left_out_of_the_end_view(bent, tmp_path):
    model, q, _ = bent
    shown, hidden = (_panels(_pixels(render.render_views(model, q, tmp_path, size=(900, 400), prefix=f"{h}_",
                                                         hide_stiff_in_end_view=h)["png"]))[1] for h in (False, True))
    assert _grey(hidden).mean() < _grey(shown).mean() - 0.004


def test_colour_range_is_shared_and_stated():
    assert render._ticks(0.0, 1.296)[0] == 0.0 and render._ticks(0.0, 1.296)[-1] == 1.296
    assert render._ticks(0.0, 1.296)[1:-1] == pytest.approx([0.4, 0.8])
    assert render._ticks(-0.05, 0.3) == pytest.approx([-0.05, 0.0, 0.1, 0.2, 0.3])


def test_title_names_the_loads():
    lat = tb.AxisymmetricLattice(2, 6, 4, 1.0)
    model = tb.Model(lat, [tb.AxialLoad(0.4), tb.RadialPinchLoad(0.1), tb.RotationLoad(0.0)], tb.Pinned(10.0))
    assert render.load_text(model) == r"$N_x$ = 0.4, $N_p$ = 0.1"
    assert render.load_text(tb.Model(lat, [tb.Bending()])) == "no load"
    batch = tb.Model(lat, [tb.AxialLoad(torch.tensor([0.1, 0.2]))], tb.Pinned(10.0, twist=0.3))
    assert render.load_text(batch) == r"$N_x$ per scene, twist = 0.3"


def test_render_rejects_bad_options(bent, tmp_path):
    model, q, _ = bent
    with pytest.raises(ValueError, match="render.field must be one of"):
        render.render_views(model, q, tmp_path, field="stress")
    with pytest.raises(ValueError, match="render.stiff_opacity"):
        render.render_views(model, q, tmp_path, stiff_opacity=2)
    with pytest.raises(ValueError, match=r"render.size must be \[width, height\]"):
        render.render_views(model, q, tmp_path, size=(10,))
    with pytest.raises(ValueError, match="render.size"):
        render.render_views(model, q, tmp_path, size=(100, 100))
    with pytest.raises(ValueError, match="render.tube_radius"):
        render.render_views(model, q, tmp_path, tube_radius=-1.0)
    with pytest.raises(ValueError, match=r"views must be one or both of \('side', 'end'\), got \('top',\)"):
        render.render_views(model, q, tmp_path, views=("top",))
    with pytest.raises(TypeError, match="side_size"):
        render.render_views(model, q, tmp_path, side_size=(10, 10))
    assert not list(tmp_path.iterdir())


def test_bad_render_option_fails_a_run_before_the_solve(tmp_path, monkeypatch):
    from test_cli import TINY, make_cfg

    from torchbundle.app import cli

    called = []
    monkeypatch.setattr(cli, "solve_scene", lambda *a, **k: called.append(1))
    with pytest.raises(ValueError, match=r"render.stiff_opacity: must be in \[0, 1\], got 1.5"):
        cli.run(make_cfg(*TINY, "render.stiff_opacity=1.5"), outdir=tmp_path)
    with pytest.raises(ValueError, match=r"render.size: must be \[width, height\] of at least \[400, 240\] pixels"):
        cli.run(make_cfg(*TINY, "render.size=[8,8]"), outdir=tmp_path)
    assert not called


@pytest.fixture
def no_gl(monkeypatch):
    """Simulate a bare machine: no EGL, OSMesa, GL or display."""
    monkeypatch.setattr(render, "find_library", lambda name: None)
    monkeypatch.setattr(render, "_mesa_drivers", lambda: [])
    monkeypatch.setattr(render.glob, "glob", lambda pattern: [])
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)


def test_missing_libraries_say_what_to_install(no_gl, bent, tmp_path):
    with pytest.raises(render.OffscreenUnavailable, match="apt-get install libegl1 libgl1-mesa-dri") as e:
        render.offscreen_backend()
    assert "libosmesa6" in str(e.value) and "VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow" in str(e.value)
    assert "render=off" in str(e.value)
    model, q, _ = bent
    # No plotter is ever created (that would segfault on such a machine).
    with pytest.raises(render.OffscreenUnavailable):
        render.render_views(model, q, tmp_path)
    assert not list(tmp_path.iterdir())


def test_missing_libraries_fail_a_run_before_the_solve(no_gl, tmp_path, monkeypatch):
    from test_cli import TINY, make_cfg

    from torchbundle.app import cli

    called = []
    monkeypatch.setattr(cli, "solve_scene", lambda *a, **k: called.append(1))
    with pytest.raises(render.OffscreenUnavailable, match="libegl1"):
        cli.run(make_cfg(*TINY, "render=on"), outdir=tmp_path)
    assert not called and not (tmp_path / "summary.json").exists()


def test_render_off_needs_no_gl(no_gl, tmp_path):
    from test_cli import TINY, make_cfg

    from torchbundle.app import cli

    s = cli.run(make_cfg(*TINY, "render=off"), outdir=tmp_path)
    assert s["files"] == {"result": "result.npz", "vtm": "bundle.vtm"}
    assert not list(tmp_path.glob("*.png"))


def test_backend_choice(monkeypatch):
    libs = {"OSMesa": "libOSMesa.so.8"}
    monkeypatch.setattr(render, "find_library", lambda name: libs.get(name))
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW", raising=False)
    assert render.offscreen_backend() == "osmesa"
    import os

    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkOSOpenGLRenderWindow"
    libs.clear()
    with pytest.raises(render.OffscreenUnavailable, match="VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow but "
                                                          "libOSMesa was not found"):
        render.offscreen_backend()
    monkeypatch.setenv("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    with pytest.raises(render.OffscreenUnavailable, match="libEGL or its Mesa/NVIDIA driver was not found"):
        render.offscreen_backend()
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW")
    libs.update({"EGL": "libEGL.so.1", "EGL_nvidia": "libEGL_nvidia.so.0"})
    assert render.offscreen_backend() == "egl"
    assert os.environ["VTK_DEFAULT_OPENGL_WINDOW"] == "vtkEGLRenderWindow"
    libs.clear()
    libs.update({"GL": "libGL.so.1", "X11": "libX11.so.6"})
    monkeypatch.delenv("VTK_DEFAULT_OPENGL_WINDOW")
    monkeypatch.setenv("DISPLAY", ":0")
    assert render.offscreen_backend() == "x"
