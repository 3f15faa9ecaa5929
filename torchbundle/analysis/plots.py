"""Figures of the analysis (matplotlib) and a load-path animation (PyVista + imageio).

Each function writes one file (through :func:`torchbundle.io.atomic_path`) and
returns its path; none opens a window. The figures are drawn with matplotlib's
object API on an Agg canvas (:func:`torchbundle._optional.figure`), so the
caller's pyplot backend is never switched.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .._optional import figure, require
from ..io import atomic_path
from .classify import LABELS

#: One colour per label, fixed so that figures compare.
LABEL_COLOURS = {"straight": "#bdbdbd", "pinched": "#4393c3", "internal_buckling": "#fdb863",
                 "breakthrough": "#d6604d", "torsional_buckling": "#5aae61", "rotated": "#8073ac"}


def _subplots(*grid, figsize):
    fig = figure(figsize=figsize)
    return fig, fig.subplots(*grid)


def save_figure(fig, path, dpi=120) -> Path:
    """``fig.savefig`` through the atomic write (a killed run leaves the old
    file or none, never half a PNG); the format comes from ``path``'s suffix."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    return path


def _finish(fig, ax, path, title) -> Path:
    """Title, layout, save at 120 dpi: the common end of every figure."""
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)


def load_response(path, loads, shortening, deflection, *, down=None, critical=None, xlabel="axial load $N_x$",
                  title=None) -> Path:
    """End shortening and maximum lateral deflection against load.

    Args:
        path: output image file.
        loads, shortening, deflection: (M,) arrays of the increasing path.
        down: optional ``(loads, shortening, deflection)`` of the decreasing path.
        critical: a load to mark (dashed line), e.g. the Euler load.
    """
    fig, axes = _subplots(1, 2, figsize=(9, 3.4))
    for ax, y, name in ((axes[0], shortening, "end shortening $(L - x_n)/L$"),
                        (axes[1], deflection, "max lateral deflection")):
        ax.plot(loads, y, "o-", label="load increasing")
        if down is not None:
            ax.plot(down[0], down[1 if ax is axes[0] else 2], "x--", label="load decreasing")
        if critical is not None:
            ax.axvline(critical, color="k", ls=":", label=f"critical load {critical:.4g}")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _finish(fig, axes[0], path, None)


def eigenvalues_vs_load(path, loads, eigenvalues, *, critical=None, xlabel="axial load $N_x$", title=None) -> Path:
    """The lowest Hessian eigenvalues (M, k) against load, the critical load marked."""
    ev = np.atleast_2d(np.asarray(eigenvalues, dtype=float))
    if ev.shape[0] != len(loads):
        ev = ev.T
    fig, ax = _subplots(figsize=(5, 3.4))
    for i in range(ev.shape[1]):
        ax.plot(loads, ev[:, i], "o-", ms=3, label=f"$\\lambda_{i + 1}$")
    ax.axhline(0, color="k", lw=0.8)
    if critical is not None:
        ax.axvline(critical, color="r", ls="--", label=f"critical load {critical:.5g}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("lowest Hessian eigenvalues")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _finish(fig, ax, path, title)


def convergence(path, ns, errors: dict, *, title=None) -> Path:
    """Relative error of critical loads against n (log-log), one line a condition, with fitted orders."""
    fig, ax = _subplots(figsize=(5, 3.6))
    ns = np.asarray(ns, dtype=float)
    for name, err in errors.items():
        err = np.abs(np.asarray(err, dtype=float))
        order = -np.polyfit(np.log(ns), np.log(err), 1)[0]
        ax.loglog(ns, err, "o-", label=f"{name} (order {order:.2f})")
    ax.set_xlabel("n (edges per filament)")
    ax.set_ylabel("relative error of the critical load")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _finish(fig, ax, path, title)


def phase_diagram(path, nx: Sequence[float], np_: Sequence[float], labels, *, converged=None, folded=None,
                  title=None) -> Path:
    """Labels on a grid of (N_x, N_p): ``labels[i][j]`` is the label at ``(nx[j], np_[i])``.

    Unconverged scenes are drawn hollow; ``folded[i][j]`` True adds a black
    cross (most filaments folded back: a collapse).
    """
    fig, ax = _subplots(figsize=(5.6, 3.8))
    seen = set()
    for i, p in enumerate(np_):
        for j, x in enumerate(nx):
            lab = labels[i][j]
            ok = True if converged is None else bool(converged[i][j])
            ax.scatter([x], [p], s=260, marker="s", edgecolors=LABEL_COLOURS[lab], linewidths=2,
                       facecolors=LABEL_COLOURS[lab] if ok else "none",
                       label=lab if lab not in seen else None)
            seen.add(lab)
            if folded is not None and folded[i][j]:
                ax.scatter([x], [p], s=120, marker="x", color="k", label="folded back" if "f" not in seen else None)
                seen.add("f")
    ax.set_xlabel("axial load $N_x$")
    ax.set_ylabel("radial pinch $N_p$")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _finish(fig, ax, path, title)


def consistency(path, loads, fractions, *, level=None, critical=None, label="breakthrough", title=None) -> Path:
    """Fraction of seeds showing ``label`` against load (thesis 8.2.2)."""
    fig, ax = _subplots(figsize=(5, 3.4))
    ax.plot(loads, fractions, "o-")
    if level is not None:
        ax.axhline(level, color="k", ls=":", label=f"level {level:g}")
    if critical is not None:
        ax.axvline(critical, color="r", ls="--", label=f"critical load {critical:.4g}")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("axial load $N_x$")
    ax.set_ylabel(f"fraction of seeds: {label}")
    ax.grid(alpha=0.3)
    if level is not None or critical is not None:
        ax.legend(fontsize=8)
    return _finish(fig, ax, path, title)


def animate_path(path, model_of_load, steps, *, size=(1200, 480), fps=2) -> Path:
    """A GIF of a load path: one off-screen figure (side and end view,
    :func:`torchbundle.render.render_figure`) a step, titled with the step's
    direction, load and label.

    Args:
        path: the ``.gif`` file.
        model_of_load: ``load -> Model`` (the path's ``build``).
        steps: :class:`~torchbundle.continuation.Step` objects (single scenes).
        size: the largest frame, [width, height] pixels.
    """
    import tempfile

    imageio = require("imageio.v2", "the load-path GIF")

    from .. import render

    frames = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, st in enumerate(steps):
            model = model_of_load(st.load)
            png = render.render_figure(model, st.q, Path(tmp) / f"{i:03d}.png", size=tuple(size),
                                       title=f"{st.direction}  load {st.load:.4g}  {st.label}")
            frames.append(np.asarray(imageio.imread(png))[..., :3])
    # Each figure fits its bundle, so frames differ a little in size: pad them to one (white).
    h = max(f.shape[0] for f in frames)
    w = max(f.shape[1] for f in frames)
    frames = [np.pad(f, ((0, h - f.shape[0]), (0, w - f.shape[1]), (0, 0)), constant_values=255) for f in frames]
    path = Path(path)
    with atomic_path(path) as tmp:
        imageio.mimsave(tmp, frames, format="GIF", duration=1.0 / fps, loop=0)
    return path


__all__ = ["LABEL_COLOURS", "load_response", "eigenvalues_vs_load", "convergence", "phase_diagram", "consistency",
           "animate_path"]
assert set(LABEL_COLOURS) == set(LABELS)
