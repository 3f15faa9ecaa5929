"""Off-screen PyVista renders and the ParaView file of a bundle.

* :func:`point_fields`: per-node fields (curvature, displacement, ...), (F, n+1).
* :func:`bundle_multiblock` / :func:`write_vtm`: one polyline a filament with
  those fields as point data, saved as ``bundle.vtm`` (ParaView opens it).
* :func:`render_figure` / :func:`render_views`: one PNG with a side and an
  end view side by side, filaments as lit tubes coloured by a field
  (curvature by default) with one colour bar, the stiff sheath as a light
  outline, a title with the scene's name, loads and label, and axes.

Rendering needs no display but an off-screen OpenGL: EGL (Debian:
``libegl1 libgl1-mesa-dri``) or OSMesa (``libosmesa6`` with
``VTK_DEFAULT_OPENGL_WINDOW=vtkOSOpenGLRenderWindow``). VTK segfaults when
it creates a window without either, so :func:`offscreen_backend` looks for
the libraries first and raises :class:`OffscreenUnavailable` saying what to
install. PyVista is imported only when a function needs it.
"""
from __future__ import annotations

import ctypes.util
import glob
import os
from pathlib import Path

import numpy as np
import torch

from ._optional import figure, require
from .defaults import RENDER_FIELDS
from .geometry import half_angle_ratio
from .io import atomic_path

FIELDS = RENDER_FIELDS  # the one list (torchbundle/defaults.py)
_OSMESA_WINDOW = "vtkOSOpenGLRenderWindow"
_EGL_WINDOW = "vtkEGLRenderWindow"
INSTALL_HINT = (
    "Off-screen rendering needs EGL or OSMesa. On Debian/Ubuntu install EGL with "
    "`apt-get install libegl1 libgl1-mesa-dri`, or OSMesa with `apt-get install libosmesa6` and set "
    f"VTK_DEFAULT_OPENGL_WINDOW={_OSMESA_WINDOW}; or skip the PNGs with render=off "
    "(bundle.vtm and result.npz are still written).")


class OffscreenUnavailable(RuntimeError):
    """No off-screen OpenGL library was found (see :data:`INSTALL_HINT`)."""


# -- detection ----------------------------------------------------------------
def find_library(name: str) -> str | None:
    """``ctypes.util.find_library`` (a seam for tests that simulate absence)."""
    return ctypes.util.find_library(name)


def _egl_vendor() -> bool:
    """A glvnd EGL vendor (Mesa or NVIDIA) and, for Mesa, its DRI drivers."""
    if find_library("EGL_nvidia"):
        return True
    if not find_library("EGL_mesa"):
        # A non-glvnd libEGL is its own vendor; glvnd lists vendors in json files.
        jsons = glob.glob("/usr/share/glvnd/egl_vendor.d/*.json") + glob.glob("/etc/glvnd/egl_vendor.d/*.json")
        if jsons:
            return True
        return find_library("EGL") is not None and not _is_glvnd()
    return bool(_mesa_drivers())


def _is_glvnd() -> bool:
    return find_library("GLdispatch") is not None


def _mesa_drivers() -> list[str]:
    pats = ["/usr/lib/*/dri/*swrast_dri.so", "/usr/lib/dri/*swrast_dri.so", "/usr/lib64/dri/*swrast_dri.so",
            "/usr/lib/*/libgallium*.so", "/usr/lib64/libgallium*.so"]
    return [p for pat in pats for p in glob.glob(pat)]


def offscreen_backend() -> str:
    """``"egl"``, ``"osmesa"`` or ``"x"``: how VTK will render off-screen.

    ``VTK_DEFAULT_OPENGL_WINDOW`` chosen by the user is honoured (and its
    library checked); otherwise EGL is preferred, then OSMesa (setting the
    variable), then an X display. Raises :class:`OffscreenUnavailable` with
    what to install when none is there.
    """
    chosen = os.environ.get("VTK_DEFAULT_OPENGL_WINDOW", "")
    if chosen == _OSMESA_WINDOW:
        if find_library("OSMesa"):
            return "osmesa"
        raise OffscreenUnavailable(f"VTK_DEFAULT_OPENGL_WINDOW={_OSMESA_WINDOW} but libOSMesa was not found. "
                                   + INSTALL_HINT)
    if chosen == _EGL_WINDOW:
        if find_library("EGL") and _egl_vendor():
            return "egl"
        raise OffscreenUnavailable(f"VTK_DEFAULT_OPENGL_WINDOW={_EGL_WINDOW} but libEGL or its Mesa/NVIDIA "
                                   "driver was not found. " + INSTALL_HINT)
    if find_library("EGL") and _egl_vendor():
        if not os.environ.get("DISPLAY"):
            # Without this VTK first tries X, warns "bad X server connection", then falls back.
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = _EGL_WINDOW
        return "egl"
    if find_library("OSMesa"):
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = _OSMESA_WINDOW
        return "osmesa"
    if os.environ.get("DISPLAY") and find_library("GL") and find_library("X11"):
        return "x"
    raise OffscreenUnavailable("No off-screen OpenGL found (no libEGL with a driver, no libOSMesa, no X "
                               "display). " + INSTALL_HINT)


# -- fields -------------------------------------------------------------------
def point_fields(model, q: torch.Tensor) -> dict[str, np.ndarray]:
    """Per-node fields of one state ``q`` (2, F, n), each (F, n+1):

    * ``curvature``: ``κ = (2/r) tan(ψ/2)`` at joints ``k = 1..n-1`` (ψ the
      angle between the adjacent edges; docs/model.md §3's bending density is
      ``tan²(ψ/2)``); 0 at the end nodes, which have no joint;
    * ``displacement``: ``|x - x_ref|``;
    * ``radial_displacement``: change of the distance from the lattice axis;
    * ``x``: the axial coordinate.
    """
    lat = model.lattice
    q = model.check_state(q)
    if q.ndim != 3:
        raise ValueError(f"q must be one state (2, F, n), got {tuple(q.shape)}")
    with torch.no_grad():
        x = model.positions(q)
        th, ph = q[0], q[1]
        ratio = half_angle_ratio(th[:, :-1], ph[:, :-1], th[:, 1:], ph[:, 1:]).clamp_min(0)
        kappa = torch.zeros(x.shape[:-1], dtype=x.dtype)
        kappa[:, 1:-1] = (2.0 / lat.r) * torch.sqrt(ratio)
        ref = lat.reference_positions().to(x.dtype)
        disp = torch.linalg.vector_norm(x - ref, dim=-1)
        rho = torch.linalg.vector_norm(x[..., 1:] - lat.axis.to(x.dtype), dim=-1)
        rho0 = torch.linalg.vector_norm(ref[..., 1:] - lat.axis.to(x.dtype), dim=-1)
    return {"curvature": kappa.cpu().numpy(), "displacement": disp.cpu().numpy(),
            "radial_displacement": (rho - rho0).cpu().numpy(), "x": x[..., 0].cpu().numpy()}


def _polyline(points: np.ndarray):
    pv = require("pyvista", "renders")

    poly = pv.PolyData(points)
    poly.lines = np.concatenate([[len(points)], np.arange(len(points))]).astype(np.int64)
    return poly


def bundle_multiblock(model, q: torch.Tensor):
    """A ``pyvista.MultiBlock`` of one polyline a filament (block
    ``filament_<f>``), point data :func:`point_fields` plus the displacement
    vector, field data ``stiff`` and ``filament``."""
    pv = require("pyvista", "renders")

    with torch.no_grad():
        x = model.positions(model.check_state(q)).cpu().numpy().astype(np.float64)
        ref = model.lattice.reference_positions().cpu().numpy()
    fields = point_fields(model, q)
    stiff = model.lattice.stiff.cpu().numpy()
    mb = pv.MultiBlock()
    for f in range(x.shape[0]):
        poly = _polyline(x[f])
        for k, v in fields.items():
            poly.point_data[k] = v[f]
        poly.point_data["displacement_vector"] = x[f] - ref[f]
        poly.field_data["stiff"] = np.array([int(stiff[f])])
        poly.field_data["filament"] = np.array([f])
        mb.append(poly, f"filament_{f}")
    return mb


def write_vtm(path, model, q: torch.Tensor) -> Path:
    """Save :func:`bundle_multiblock` as ``path`` (``.vtm``) and its folder of
    pieces. The pieces are written first, the ``.vtm`` that points to them last."""
    import shutil
    import tempfile

    path = Path(path)
    if path.suffix != ".vtm":
        raise ValueError(f"path must end in .vtm, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    mb = bundle_multiblock(model, q)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", suffix=".tmpdir", dir=path.parent))
    try:
        mb.save(tmpdir / path.name)
        pieces = tmpdir / path.stem
        final_pieces = path.parent / path.stem
        if final_pieces.exists():
            shutil.rmtree(final_pieces)
        if pieces.exists():
            os.replace(pieces, final_pieces)
        os.replace(tmpdir / path.name, path)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return path


# -- renders ------------------------------------------------------------------
FIELD_TITLES = {"curvature": "curvature κ", "displacement": "displacement |x − x₀|",
                "radial_displacement": "radial displacement Δρ", "x": "axial position x"}
# (term name, coefficient, symbol in the title) of every load a title reports.
LOAD_SYMBOLS = (("axial", "force", r"$N_x$"), ("pinch", "force_y", r"$N_y$"), ("pinch", "force_z", r"$N_z$"),
                ("radial_pinch", "force", r"$N_p$"), ("rotation", "force", r"$N_\mathrm{rot}$"),
                ("pinned", "twist", "twist"))
# The two views: the camera's direction and up vector. Side: looking along +y
# at the x-z plane (x to the right); end: looking down the axis from the far
# end towards the base (y to the right, z up, as in a cross-section plot).
SIDE_AZIMUTH = 30.0  # degrees the side view turns towards the far end, so that the rings open into ellipses
_a = np.radians(SIDE_AZIMUTH)
VIEWS = {"side": ((-float(np.sin(_a)), float(np.cos(_a)), 0.0), (0.0, 0.0, 1.0), (None, "z")),
         "end": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0), ("y", "z"))}


def load_text(model) -> str:
    """The model's non-zero loads as ``"N_x = 0.4, N_p = 0.1"`` (mathtext symbols), for titles."""
    parts = []
    for name, attr, sym in LOAD_SYMBOLS:
        term = model.term(name)
        if term is None:
            continue
        v = getattr(term, attr)
        if v.ndim:
            parts.append(f"{sym} per scene")
        elif float(v) != 0:
            parts.append(f"{sym} = {float(v):.4g}")
    return ", ".join(parts) if parts else "no load"


def _default_tube_radius(lattice) -> float:
    """0.1 of the median neighbour distance: thin enough that neighbouring
    filaments stay apart in both views (0.02 L for a lone filament)."""
    base = lattice.base[:, 1:].cpu().numpy()
    pairs = lattice.pairs.cpu().numpy()
    if len(pairs):
        d = np.linalg.norm(base[pairs[:, 1]] - base[pairs[:, 0]], axis=-1)
        return 0.1 * float(np.median(d))
    return 0.02 * lattice.length


def check_options(field: str = "curvature", stiff_opacity: float = 0.3, size=(1800, 760),
                  tube_radius: float | None = None, cmap: str = "viridis", **_) -> None:
    """Validate render options (the ``render`` config group); ValueError names the key."""
    _check_cmap(cmap)
    if field not in FIELDS:
        raise ValueError(f"render.field must be one of {FIELDS}, got {field!r}")
    if not (0.0 <= float(stiff_opacity) <= 1.0):
        raise ValueError(f"render.stiff_opacity must be in [0, 1], got {stiff_opacity}")
    if len(size) != 2 or int(size[0]) < 400 or int(size[1]) < 240:
        raise ValueError(f"render.size must be [width, height] of at least [400, 240] pixels, got {list(size)}")
    if tube_radius is not None and not float(tube_radius) > 0:
        raise ValueError(f"render.tube_radius must be > 0 or null, got {tube_radius}")


def _check_cmap(cmap) -> None:
    """The colour bar is matplotlib's, so the map must be one of its names
    (a bad one failed only after the solve, in the render)."""
    colormaps = require("matplotlib", "renders").colormaps
    if not isinstance(cmap, str) or cmap not in colormaps:
        raise ValueError(f"render.cmap must be a matplotlib colormap name (e.g. viridis, magma, coolwarm; "
                         f"a name ending in _r reverses it), got {cmap!r}")


def _tubes(points: np.ndarray, values: np.ndarray, which: np.ndarray, radius: float):
    """Tubes along the polylines ``points[f]`` (F, N, 3) of the filaments in
    ``which``, point data ``"value"``; None if there are none."""
    pv = require("pyvista", "renders")

    idx = np.nonzero(which)[0]
    if len(idx) == 0:
        return None
    npts = points.shape[1]
    poly = pv.PolyData(points[idx].reshape(-1, 3))
    poly.lines = np.concatenate([np.concatenate([[npts], i * npts + np.arange(npts)])
                                 for i in range(len(idx))]).astype(np.int64)
    poly.point_data["value"] = values[idx].reshape(-1)
    return poly.tube(radius=radius, n_sides=16, capping=True)


def _sheath_outline(points: np.ndarray, lattice, radius: float, layers=None):
    """Thin tubes round the sheath: at each node layer (all by default), the
    closed polygon through the boundary filaments' nodes in angular order
    (the cross-section of the sheath at that layer)."""
    pv = require("pyvista", "renders")

    from .energy.containment import boundary_cycle

    ring = boundary_cycle(lattice).cpu().numpy()
    layers = points[ring].transpose(1, 0, 2)[slice(None) if layers is None else list(layers)]  # (layers, B, 3)
    B = len(ring)
    pts = layers.reshape(-1, 3)
    lines = np.concatenate([np.concatenate([[B + 1], k * B + np.arange(B), [k * B]]) for k in range(len(layers))])
    poly = pv.PolyData(pts)
    poly.lines = lines.astype(np.int64)
    return poly.tube(radius=radius, n_sides=8)


def _shoot(meshes, view: str, centre: np.ndarray, half_h: float, w: int, h: int) -> np.ndarray:
    """One parallel-projection view (h, w, 3) of ``meshes`` [(mesh, kwargs)],
    its centre at ``centre`` and ``half_h`` world units from centre to top."""
    pv = require("pyvista", "renders")

    d, up, _ = VIEWS[view]
    d = np.asarray(d)
    pl = pv.Plotter(off_screen=True, window_size=[w, h])
    try:
        pl.set_background("white")
        for mesh, kw in meshes:
            pl.add_mesh(mesh, **kw)
        pl.enable_parallel_projection()
        pl.enable_depth_peeling()
        pl.enable_anti_aliasing("ssaa")
        span = max(float(np.ptp(np.concatenate([np.asarray(m.points) for m, _ in meshes]) @ d)), 1.0)
        cam = pl.camera
        cam.focal_point = centre.tolist()
        cam.position = (centre - d * (4 * span + 1.0)).tolist()
        cam.up = list(up)
        cam.parallel_scale = half_h
        pl.reset_camera_clipping_range()
        return np.asarray(pl.screenshot(return_img=True))[..., :3]
    finally:
        pl.close()


def _ticks(vmin: float, vmax: float) -> list[float]:
    """Round ticks inside [vmin, vmax] and both ends, so the bar states its range."""
    MaxNLocator = require("matplotlib.ticker", "figures").MaxNLocator
    inside = [t for t in MaxNLocator(4).tick_values(vmin, vmax) if vmin < t < vmax
              and min(t - vmin, vmax - t) > 0.08 * (vmax - vmin)]
    return [vmin] + inside + [vmax]


def render_figure(model, q: torch.Tensor, path, *, field: str = "curvature", name: str | None = None,
                  label: str | None = None, title: str | None = None, cmap: str = "viridis",
                  stiff_opacity: float = 0.3, hide_stiff_in_end_view: bool = False,
                  tube_radius: float | None = None, size=(1800, 760), views=("side", "end"),
                  dpi: int = 100) -> Path:
    """One PNG of state ``q`` (2, F, n): a side and an end view side by side.

    * Side view: the bundle seen along +y (x to the right, z up), lit tubes.
    * End view: looking down the axis from the far end (y right, z up): each
      filament's path projected on the cross-section, so a filament that
      moves sideways draws its track; where a track crosses itself, its
      largest value of ``field`` is in front.
    * Interior filaments are tubes coloured by ``field`` (one of
      :data:`FIELDS`), with one colour range, over every interior node, for
      both views and one colour bar naming the quantity. The stiff sheath is
      a light grey translucent outline (``stiff_opacity``; left out of the
      end view with ``hide_stiff_in_end_view``).
    * Both views have the same scale, fitted to the bundle, and real axes in
      the lattice's length units.
    * ``views`` picks the panels (both by default, in the order side, end).
    * The title is ``title``, or ``"<name> · <loads> · <label>"`` from the
      model's loads (:func:`load_text`) and the given ``name``/``label``.

    The figure is composed with matplotlib's object API on an Agg canvas
    (no pyplot, no backend switch). Returns ``path``.
    """
    check_options(field=field, stiff_opacity=stiff_opacity, size=size, tube_radius=tube_radius)
    views = tuple(views)
    if not views or any(v not in VIEWS for v in views) or len(set(views)) < len(views):
        raise ValueError(f"views must be one or both of {tuple(VIEWS)}, got {views!r}")
    offscreen_backend()
    require("pyvista", "renders")
    ScalarMappable = require("matplotlib.cm", "figures").ScalarMappable
    Normalize = require("matplotlib.colors", "figures").Normalize

    path = Path(path)
    with torch.no_grad():
        x = model.positions(model.check_state(q)).cpu().numpy().astype(np.float64)
    values = point_fields(model, q)[field]
    stiff = model.lattice.stiff.cpu().numpy().astype(bool)
    inner = ~stiff if (~stiff).any() else np.ones_like(stiff)
    show_sheath = bool((~inner).any())
    radius = float(tube_radius) if tube_radius is not None else _default_tube_radius(model.lattice)
    vmin, vmax = float(values[inner].min()), float(values[inner].max())
    if vmax <= vmin:
        vmax = vmin + max(abs(vmin), 1.0) * 1e-9
    look = dict(scalars="value", cmap=cmap, clim=(vmin, vmax), smooth_shading=True, show_scalar_bar=False,
                ambient=0.2, diffuse=0.8, specular=0.35, specular_power=25)
    sheath_look = dict(color="#a8a8a8", opacity=float(stiff_opacity), smooth_shading=True)
    outline_look = dict(color="#c4c4c4", lighting=False)

    # The end view: parallel projection down the axis ignores depth, so depth
    # is free to order what is in front: a node's depth is its value (largest
    # nearest the camera), and the sheath lies behind everything.
    d_end = np.asarray(VIEWS["end"][0])
    flat = x - (x @ d_end)[..., None] * d_end
    extent = max(float(np.ptp(x[..., 1:])), model.lattice.length, 1e-9)
    rank = (values - vmin) / (vmax - vmin)
    end_pts = flat - (rank * extent)[..., None] * d_end
    end_pts[~inner] = flat[~inner] + extent * d_end

    panels = {}
    for view, pts in (("side", x), ("end", end_pts)):
        if view not in views:
            continue
        d, up, _ = VIEWS[view]
        right = np.cross(d, up)
        pieces = [(_tubes(pts, values, inner, radius), look)]
        if show_sheath and view == "side":
            pieces.append((_tubes(pts, values, ~inner, 0.7 * radius), sheath_look))
            pieces.append((_sheath_outline(pts, model.lattice, 0.25 * radius, layers=(0, -1)), outline_look))
        elif show_sheath and not hide_stiff_in_end_view:
            pieces.append((_sheath_outline(pts, model.lattice, 0.25 * radius), outline_look))
        shown = np.concatenate([np.asarray(m.points) for m, _ in pieces])
        u, v = shown @ right, shown @ np.asarray(up)
        pad = 0.03 * max(np.ptp(u), np.ptp(v)) + 2 * radius
        panels[view] = dict(pieces=pieces, right=right, up=np.asarray(up),
                           u=(u.min() - pad, u.max() + pad), v=(v.min() - pad, v.max() + pad))

    # Layout in pixels: title, panel titles, panels, tick labels; colour bar on the right.
    W, H = int(size[0]), int(size[1])
    top, sub, bottom, left, gap, right_m = 0.10 * H, 34, 62, 70, 95, 170
    Hp, Wp = H - top - sub - bottom, W - left - gap - right_m
    hmax = max(np.ptp(vw["v"]) for vw in panels.values())
    widths = {k: float(np.ptp(vw["u"])) for k, vw in panels.items()}
    s = min(Hp / hmax, Wp / sum(widths.values()))  # pixels per length unit, both views
    ph = int(round(s * hmax))
    # The canvas shrinks to the content: no blank band on the side that does not bind.
    W = int(round(left + s * sum(widths.values()) + gap + right_m))
    H = int(round(top + sub + ph + bottom))
    x0, y0 = left, bottom

    fig = figure(figsize=(W / dpi, H / dpi), dpi=dpi)
    panel_titles = {"side": f"side, turned {SIDE_AZIMUTH:g}° towards the far end", "end": "end, down the axis from the far end"}
    for view in panels:
        vw = panels[view]
        pw = int(round(s * widths[view]))
        uc, vc = 0.5 * sum(vw["u"]), 0.5 * sum(vw["v"])
        centre = uc * vw["right"] + vc * vw["up"]
        img = _shoot(vw["pieces"], view, centre, 0.5 * ph / s, pw, ph)
        ax = fig.add_axes([x0 / W, y0 / H, pw / W, ph / H])
        half_w, half_h = 0.5 * pw / s, 0.5 * ph / s
        ax.imshow(img, extent=(uc - half_w, uc + half_w, vc - half_h, vc + half_h), interpolation="antialiased")
        xl, yl = VIEWS[view][2]
        ax.set_ylabel(yl, fontsize=12, labelpad=4, rotation=0)
        if xl is None:  # oblique: the horizontal is no coordinate axis; z (vertical) gives the scale
            ax.set_xticks([])
        else:
            ax.set_xlabel(xl, fontsize=12, labelpad=2)
        ax.tick_params(labelsize=10, direction="out")
        for sp in ax.spines.values():
            sp.set_color("#777777")
        ax.set_title(panel_titles[view], fontsize=12, pad=6)
        x0 += pw + gap

    cax = fig.add_axes([(W - right_m + 40) / W, y0 / H, 22 / W, ph / H])
    bar = fig.colorbar(ScalarMappable(norm=Normalize(vmin, vmax), cmap=cmap), cax=cax)
    ticks = _ticks(vmin, vmax)
    bar.set_ticks(ticks)
    bar.set_ticklabels([f"{t:.3g}" for t in ticks])
    bar.ax.tick_params(labelsize=10)
    bar.set_label(FIELD_TITLES[field], fontsize=12)
    bar.outline.set_edgecolor("#777777")
    if title is None:
        title = " · ".join(p for p in (name, load_text(model), label) if p)
    fig.text(0.5, 1 - 0.55 * top / H, title, ha="center", va="center", fontsize=16)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(str(tmp), format="png", dpi=dpi, facecolor="white")
    return path


def render_views(model, q: torch.Tensor, outdir, *, prefix: str = "", **options) -> dict[str, Path]:
    """:func:`render_figure` into ``outdir/<prefix>bundle.png``; returns ``{"png": path}``."""
    return {"png": render_figure(model, q, Path(outdir) / f"{prefix}bundle.png", **options)}


__all__ = ["FIELDS", "FIELD_TITLES", "INSTALL_HINT", "OffscreenUnavailable", "bundle_multiblock", "check_options",
           "load_text", "offscreen_backend", "point_fields", "render_figure", "render_views", "write_vtm"]
