"""Torsion by displacement (beyond the thesis; docs/model.md §4 ``Pinned(c3, twist)``).

The far end's cross-section is turned through a prescribed angle ``τ`` (the
pinned condition's ``twist``) and the bundle relaxes. The torque needed to
hold it there is the derivative of the equilibrium energy,
``T(τ) = dE*(τ)/dτ``; at a minimum ``∂E/∂q = 0``, so (envelope theorem)
``dE*/dτ = ∂E/∂τ`` at fixed ``q*``, which autograd gives directly from the
twist as a tensor with ``requires_grad``.

* :func:`torque`: ``∂E/∂τ`` at a state, by autograd.
* :func:`sweep`: a continuation in ``τ``, each solve started from the
  previous minimum.
* :func:`plot_torque`: torque against twist.

The command-line job (``python -m torchbundle experiment=twist/asm_twist_sweep``)
is :func:`torchbundle.app.jobs.twist_sweep`.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from ._checks import check_reals, is_real
from .boundary import Pinned
from .defaults import GTOL
from .model import Model
from .solvers import Result, minimize

__all__ = ["pinned_term", "set_twist", "torque", "sweep", "plot_torque"]


def pinned_term(model: Model) -> Pinned:
    """The model's :class:`~torchbundle.Pinned` condition (ValueError if none)."""
    for t in model.terms:
        if isinstance(t, Pinned):
            return t
    raise ValueError("model: torsion by displacement turns the pinned end, but the model has no Pinned "
                     "condition (bc=clamped_clamped, clamped_pinned or pinned_pinned)")


def set_twist(model: Model, angle) -> None:
    """Set the pinned end's twist (radians): a number, or (S,) for a batch."""
    p = pinned_term(model)
    bad = TypeError(f"angle must be a number or a 1-D tensor of one per scene, got {angle!r}")
    if isinstance(angle, torch.Tensor):
        if not (angle.is_floating_point() or angle.dtype in (torch.int32, torch.int64)):
            raise bad
    elif not is_real(angle):
        angle_array = np.asarray(angle) if isinstance(angle, (list, tuple, np.ndarray)) else None
        if angle_array is None or angle_array.dtype.kind not in "iuf":
            raise bad
    value = torch.as_tensor(angle, dtype=p.twist.dtype, device=p.twist.device).detach().clone()
    if value.ndim > 1 or not bool(torch.isfinite(value).all()):
        raise ValueError(f"angle must be a finite number or a 1-D tensor of one per scene, got {angle!r}")
    p.twist = value


def torque(model: Model, q: torch.Tensor) -> torch.Tensor:
    """``∂E/∂τ`` at state ``q`` (..., 2, F, n), by autograd: shape (...), or
    (S,) for a batch of scenes with per-scene twists. At an equilibrium this
    is the torque ``dE*/dτ`` holding the end cross-section at its twist."""
    p = pinned_term(model)
    old = p.twist
    tw = old.detach().clone().requires_grad_(True)
    p.twist = tw
    try:
        with torch.enable_grad():
            e = model.energy(q.detach())
            (g,) = torch.autograd.grad(e.sum(), tw)
    finally:
        p.twist = old
    if g.ndim == 0 and e.ndim > 0:  # a shared twist: one derivative per scene needs the loop
        return torch.stack([torque(model, qs) for qs in q])
    return g.detach()


def sweep(model: Model, angles: Sequence[float], q0: torch.Tensor, *, method: str = "scipy", gtol: float = GTOL,
          max_iter: int = 10000, time_limit: float | None = None,
          callback: Callable[[int, float, Result], None] | None = None) -> dict:
    """Continuation in twist: solve at ``angles[0]`` from ``q0``, then at each
    next angle from the previous minimum.

    Returns a dict of numpy arrays over the angles: ``angle``, ``energy``,
    ``torque`` (autograd ``∂E/∂τ`` at each minimum), ``grad_rms``,
    ``converged``, ``iterations``, ``energies`` (name -> array) and ``q``
    (A, 2, F, n). ``callback(i, angle, result)`` runs after each solve.
    """
    angles = check_reals("angles", angles)
    if not angles:
        raise ValueError(f"angles must be a non-empty list of finite numbers (radians), got {angles!r}")
    pinned_term(model)
    q = model.check_state(q0)
    out: dict = {k: [] for k in ("angle", "energy", "torque", "grad_rms", "converged", "iterations", "q")}
    energies: dict[str, list] = {}
    for i, a in enumerate(angles):
        set_twist(model, a)
        res = minimize(model, q, method=method, gtol=gtol, max_iter=max_iter, time_limit=time_limit)
        q = res.q
        out["angle"].append(a)
        out["energy"].append(float(res.energy))
        out["torque"].append(float(torque(model, q)))
        out["grad_rms"].append(float(res.grad_rms))
        out["converged"].append(bool(res.converged))
        out["iterations"].append(int(res.iterations))
        out["q"].append(q.detach().cpu().numpy())
        for name, e in res.energies.items():
            energies.setdefault(name, []).append(float(e))
        if callback is not None:
            callback(i, a, res)
    result = {k: np.asarray(v) for k, v in out.items()}
    result["energies"] = {k: np.asarray(v) for k, v in energies.items()}
    return result


def _angles(params) -> list[float]:
    if params.get("angles") is not None:
        return [float(a) for a in params["angles"]]
    top, steps = float(params.get("max_twist", 1.0)), int(params.get("steps", 9))
    if steps < 2:
        raise ValueError(f"params.steps must be >= 2, got {steps}")
    return list(np.linspace(0.0, top, steps))


def plot_torque(path: Path, data: dict, title: str = "") -> Path:
    """Torque against twist (PNG), with the small-twist slope (torsional stiffness) dashed."""
    from ._optional import figure
    from .analysis.plots import save_figure

    a, T, conv = data["angle"], data["torque"], data["converged"]
    fig = figure(figsize=(6.4, 4.4))
    ax = fig.subplots()
    ax.plot(a, T, "-", color="tab:blue", lw=1.5)
    ax.plot(a[conv], T[conv], "o", color="tab:blue", label="torque dE*/dτ (autograd)")
    if (~conv).any():
        ax.plot(a[~conv], T[~conv], "x", color="tab:red", ms=8, label="not converged")
    nz = np.nonzero(a > 0)[0]
    if len(nz):
        k = T[nz[0]] / a[nz[0]]
        ax.plot(a, k * a, "--", color="grey", lw=1, label=f"small-twist slope {k:.3g}")
    ax.set_xlabel("twist τ of the pinned end (rad)")
    ax.set_ylabel("torque")
    ax.axhline(0, color="black", lw=0.5)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)
