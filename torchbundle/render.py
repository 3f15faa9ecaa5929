"""Off-screen PyVista renders and the ParaView file of a bundle.

* :func:`point_fields`: per-node fields (curvature, displacement, ...), (F, n+1).
* :func:`bundle_multiblock` / :func:`write_vtm`: one polyline a filament with
  those fields as point data, saved as ``bundle.vtm`` (ParaView opens it).
* :func:`render_views`: a side and an end view as PNG, filaments as tubes
  coloured by a field (curvature by default), the stiff sheath grey and
  translucent, optionally left out of the end view (thesis Figure 6.4).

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

from .geometry import half_angle_ratio
from .io import atomic_path

FIELDS = ("curvature", "displacement", "radial_displacement", "x")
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
    import pyvista as pv

    poly = pv.PolyData(points)
    poly.lines = np.concatenate([[len(points)], np.arange(len(points))]).astype(np.int64)
    return poly


def bundle_multiblock(model, q: torch.Tensor):
    """A ``pyvista.MultiBlock`` of one polyline a filament (block
    ``filament_<f>``), point data :func:`point_fields` plus the displacement
    vector, field data ``stiff`` and ``filament``."""
    import pyvista as pv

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
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", dir=path.parent))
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
def _merged_lines(x: np.ndarray, values: np.ndarray, name: str, which: np.ndarray):
    import pyvista as pv

    idx = np.nonzero(which)[0]
    if len(idx) == 0:
        return None
    npts = x.shape[1]
    pts = x[idx].reshape(-1, 3)
    lines = np.concatenate([np.concatenate([[npts], i * npts + np.arange(npts)]) for i in range(len(idx))])
    poly = pv.PolyData(pts)
    poly.lines = lines.astype(np.int64)
    poly.point_data[name] = values[idx].reshape(-1)
    return poly


def _default_tube_radius(lattice) -> float:
    base = lattice.base[:, 1:].cpu().numpy()
    pairs = lattice.pairs.cpu().numpy()
    if len(pairs):
        d = np.linalg.norm(base[pairs[:, 1]] - base[pairs[:, 0]], axis=-1)
        return 0.3 * float(np.median(d))
    return 0.02 * lattice.length


def _frame(pl, meshes, w: int, h: int, content) -> None:
    """Fit the meshes into the top-left ``content = (fw, fh)`` fraction of a
    parallel view (the colour bar takes the rest), with a small margin."""
    cam = pl.camera
    pts = np.concatenate([np.asarray(m.points) for m in meshes]) if meshes else np.zeros((1, 3))
    d = np.asarray(cam.direction, dtype=float)
    up = np.asarray(cam.up, dtype=float)
    up = up - d * (up @ d)
    up /= np.linalg.norm(up)
    right = np.cross(d, up)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    u, v = (pts - centre) @ right, (pts - centre) @ up
    half_w, half_h = max(np.abs(u).max(), 1e-9), max(np.abs(v).max(), 1e-9)
    fw, fh = content
    scale = 1.08 * max(half_h / fh, half_w / (fw * w / h))  # parallel_scale is half the view's height
    # Move the view so the bundle sits in the middle of the content area.
    focal = centre + right * (1 - fw) * scale * (w / h) - up * (1 - fh) * scale
    dist = max(np.ptp(pts @ d), 1.0) * 4 + 1.0
    cam.focal_point = focal.tolist()
    cam.position = (focal - d * dist).tolist()
    cam.parallel_scale = scale
    pl.reset_camera_clipping_range()


def check_options(field: str = "curvature", stiff_opacity: float = 0.35, side_size=(1600, 500), end_size=(700, 700),
                  tube_radius: float | None = None, **_) -> None:
    """Validate render options (the ``render`` config group); ValueError names the key."""
    if field not in FIELDS:
        raise ValueError(f"render.field must be one of {FIELDS}, got {field!r}")
    if not (0.0 <= float(stiff_opacity) <= 1.0):
        raise ValueError(f"render.stiff_opacity must be in [0, 1], got {stiff_opacity}")
    for nm, size in (("side_size", side_size), ("end_size", end_size)):
        if len(size) != 2 or min(int(s) for s in size) < 16:
            raise ValueError(f"render.{nm} must be [width, height] of at least 16 pixels, got {list(size)}")
    if tube_radius is not None and not float(tube_radius) > 0:
        raise ValueError(f"render.tube_radius must be > 0 or null, got {tube_radius}")


def render_views(model, q: torch.Tensor, outdir, *, field: str = "curvature", hide_stiff_in_end_view: bool = True,
                 cmap: str = "viridis", stiff_opacity: float = 0.35, tube_radius: float | None = None,
                 side_size=(1600, 500), end_size=(700, 700), prefix: str = "") -> dict[str, Path]:
    """Render ``side.png`` (looking along -y at the x–z plane) and ``end.png``
    (looking down the axis) of state ``q`` (2, F, n) into ``outdir``.

    Interior filaments are tubes coloured by ``field`` (one of
    :data:`FIELDS`); in the end view, where a tube shows only its near end,
    each filament is coloured by its largest-magnitude value along its
    length. Stiff filaments are
    grey with ``stiff_opacity``, and left out of the end view when
    ``hide_stiff_in_end_view``. Returns ``{"side_png": path, "end_png": path}``.
    """
    check_options(field=field, stiff_opacity=stiff_opacity, side_size=side_size, end_size=end_size,
                  tube_radius=tube_radius)
    offscreen_backend()
    import pyvista as pv

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        x = model.positions(model.check_state(q)).cpu().numpy().astype(np.float64)
    values = point_fields(model, q)[field]
    stiff = model.lattice.stiff.cpu().numpy().astype(bool)
    radius = float(tube_radius) if tube_radius is not None else _default_tube_radius(model.lattice)
    inner = ~stiff if (~stiff).any() else np.ones_like(stiff)
    # The end view looks down the axis, where a tube shows only its near end:
    # there each filament carries its largest value along its length.
    at = np.abs(values).argmax(1)
    peak = np.repeat(values[np.arange(len(values)), at][:, None], values.shape[1], axis=1)

    def tubes(vals, which, capping, scale):
        lines = _merged_lines(x, vals, field, which)
        return lines.tube(radius=radius * scale, n_sides=12, capping=capping) if lines is not None else None

    def shoot(path: Path, size, view: str, show_stiff: bool) -> Path:
        w, h = int(size[0]), int(size[1])
        vals = values if view == "side" else peak
        vmin, vmax = float(vals[inner].min()), float(vals[inner].max())
        if vmax <= vmin:
            vmax = vmin + max(abs(vmin), 1.0) * 1e-9
        pl = pv.Plotter(off_screen=True, window_size=[w, h])
        try:
            pl.set_background("white")
            if view == "side":  # a wide picture: the colour bar on the right
                bar = dict(vertical=True, position_x=0.88, position_y=0.1, width=0.05, height=0.8, title=field)
                content = (0.84, 1.0)
            else:  # a square one: the colour bar along the bottom
                bar = dict(vertical=False, position_x=0.2, position_y=0.02, width=0.6, height=0.1,
                           title=f"{field}, largest along the filament")
                content = (1.0, 0.8)
            bar.update(color="black", n_labels=3, fmt="%.3g", title_font_size=14, label_font_size=12)
            meshes = []
            # Thinner tubes down the axis, where every filament's whole path overlaps its neighbours'.
            thin = 1.0 if view == "side" else 0.7
            inner_tubes = tubes(vals, inner, True, thin)
            if inner_tubes is not None:
                pl.add_mesh(inner_tubes, scalars=field, cmap=cmap, clim=(vmin, vmax), smooth_shading=True,
                            scalar_bar_args=bar)
                meshes.append(inner_tubes)
            stiff_tubes = tubes(vals, stiff, True, thin) if show_stiff and (~stiff).any() else None
            if stiff_tubes is not None:
                pl.add_mesh(stiff_tubes, color="grey", opacity=float(stiff_opacity), smooth_shading=True)
                meshes.append(stiff_tubes)
            pl.enable_parallel_projection()
            if view == "side":
                pl.view_xz()
            else:
                pl.view_yz()
            _frame(pl, meshes, w, h, content)
            with atomic_path(path) as tmp:
                pl.screenshot(str(tmp))
        finally:
            pl.close()
        return path

    side = shoot(outdir / f"{prefix}side.png", side_size, "side", True)
    end = shoot(outdir / f"{prefix}end.png", end_size, "end", not hide_stiff_in_end_view)
    return {"side_png": side, "end_png": end}


__all__ = ["FIELDS", "INSTALL_HINT", "OffscreenUnavailable", "bundle_multiblock", "check_options", "offscreen_backend",
           "point_fields", "render_views", "write_vtm"]
