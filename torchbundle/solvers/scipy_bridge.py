"""The numpy <-> torch bridge to SciPy, and SciPy's L-BFGS-B as a method,
in edge angles or in joint coordinates."""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from ..model import Model
from ._track import _ArrayTracker, _attach_partial, _backoff_value, _Converged, _finish
from .result import IterationInfo, Result, _stack, grad_rms


def scipy_objective(model: Model, shape=None, *, counter: list | None = None) -> Callable:
    """The numpy <-> torch bridge: ``fun(x) -> (f, g)`` for SciPy with ``jac=True``.

    ``x`` is the flattened (C order) state of shape ``shape`` (default
    ``model.state_shape``); ``f`` is a float and ``g`` a float64 array.
    Pass it to any ``scipy.optimize.minimize`` method that takes a gradient.
    """
    shape = tuple(model.state_shape if shape is None else shape)
    dtype, device = model.dtype, model.device

    def fun(x):
        q = torch.as_tensor(np.asarray(x, dtype=np.float64).reshape(shape), dtype=dtype, device=device)
        e, g = model.energy_and_grad(q)
        if counter is not None:
            counter[0] += 1
        # g is a fresh tensor each call, so a float64 view of it needs no copy
        return float(e.sum()), np.asarray(g.detach().cpu().numpy(), dtype=np.float64).ravel()

    return fun


def scipy_hessp(model: Model, shape=None) -> Callable:
    """``hessp(x, p) -> H p`` by double backward, for SciPy's Newton-Krylov methods."""
    shape = tuple(model.state_shape if shape is None else shape)

    def hessp(x, p):
        q = torch.as_tensor(np.asarray(x).reshape(shape), dtype=model.dtype, device=model.device).requires_grad_(True)
        v = torch.as_tensor(np.asarray(p).reshape(shape), dtype=model.dtype, device=model.device)
        with torch.enable_grad():
            # Eager even after tb.compile: compiled graphs have no double backward.
            (g,) = torch.autograd.grad(model._energy_eager(q).sum(), q, create_graph=True)
            (hv,) = torch.autograd.grad((g * v).sum(), q)
        return hv.detach().cpu().numpy().astype(np.float64).ravel()

    return hessp


def edges_to_joints(q: np.ndarray) -> np.ndarray:
    """Joint coordinates ``z`` of edge angles ``q`` (..., n): ``z_1 = q_1`` and
    ``z_k = q_k - q_{k-1}``, the turn of the filament at each joint."""
    return np.diff(q, axis=-1, prepend=0.0)


def joints_to_edges(z: np.ndarray) -> np.ndarray:
    """Edge angles from joint coordinates: ``q_k = z_1 + ... + z_k``."""
    return np.cumsum(z, axis=-1)


def joint_gradient(g: np.ndarray) -> np.ndarray:
    """The gradient in joint coordinates from the gradient ``g = dE/dq``
    (..., n): ``dE/dz_j = g_j + ... + g_n`` (the transpose of the cumulative sum)."""
    return np.flip(np.cumsum(np.flip(g, -1), axis=-1), -1)


def _scipy(model, q0, *, gtol, max_iter, time_limit, history_size, callback, on_nonfinite, coordinates="edges"):
    import scipy.optimize

    t0 = time.perf_counter()
    tracker = _ArrayTracker(gtol, time_limit, t0, q0.shape, model.dtype, model.device)
    fun = scipy_objective(model, q0.shape)
    history: list = []
    big = float(np.finfo(np.float64).max) / 4
    joints = [coordinates == "joints"]  # a list: a stop before gtol in joints finishes in edges
    shape = tuple(q0.shape)

    def tracked(v):
        # v: what SciPy iterates on, the angles or (joints) the turns at the joints
        x = joints_to_edges(v.reshape(shape)).ravel() if joints[0] else v
        f, g = fun(x)
        if not (math.isfinite(f) and np.isfinite(g).all()):
            tracker.reject()
            return _backoff_value(tracker, big), np.zeros_like(g)
        tracker.record_array(x, f, g)  # the state and dE/dq: the convergence test of docs/model.md §5 in both
        return f, (joint_gradient(g.reshape(shape)).ravel() if joints[0] else g)

    it = [0]

    def cb(xk):
        it[0] += 1
        history.append(tracker.best_e)
        if callback is not None:
            callback(IterationInfo(it[0], tracker.best_e, float(grad_rms(tracker.best_g)), time.perf_counter() - t0,
                                   tracker.evals))

    converged, message = False, ""

    def start(x):
        return edges_to_joints(x.reshape(shape)).ravel() if joints[0] else x

    x0 = start(q0.detach().cpu().numpy().astype(np.float64).ravel())
    try:
        for restart in range(3):
            e_start = tracker.best_e
            try:
                out = scipy.optimize.minimize(tracked, x0, jac=True, method="L-BFGS-B", callback=cb,
                                              options=dict(maxiter=max_iter - it[0], maxfun=max(50 * max_iter, 15000),
                                                           maxcor=history_size, gtol=0.0, ftol=0.0))
                message = f"scipy stopped before gtol: {out.message}"
            except _Converged:
                converged = not tracker.timed_out
                message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
                break
            # As for torch's L-BFGS: an early stop after progress (a float32 energy
            # that stopped changing, a start near a fold) gets a fresh memory.
            if (tracker.best_q is None or tracker.blocked or it[0] >= max_iter or restart == 2
                    or not tracker.best_e < e_start):
                break
            # In joint coordinates a stiff end penalty leaves SciPy's line search
            # a floor (gradient RMS ~1e-7 at Pinned(1e3), ~1e-6 at 1e4, n = 64):
            # the rest of the way is in the angles themselves.
            joints[0] = False
            x0 = start(tracker.best_x.copy())
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, it[0], t0, "scipy", history)
        raise
    if tracker.best_q is not None and (not history or history[-1] != tracker.best_e):
        history.append(tracker.best_e)  # the state returned (the converging evaluation comes after the last callback)
    return _finish(model, tracker, q0, converged, it[0], t0, message, "scipy", history, on_nonfinite,
                   hit_max_iter=it[0] >= max_iter)


def _scipy_batch(model, q0, **kw):
    t0 = time.perf_counter()
    S = q0.shape[0]
    batched = model.batch_size() is not None
    results = []
    try:
        limit = kw.get("time_limit")
        for s in range(S):
            # time_limit bounds the whole batch: each scene gets what is left
            left = None if limit is None else max(limit - (time.perf_counter() - t0), 1e-3)
            results.append(_scipy(model.select(s) if batched else model, q0[s], **{**kw, "time_limit": left}))
    except KeyboardInterrupt as exc:
        if getattr(exc, "result", None) is not None:
            done = results + [exc.result]
            for s in range(len(done), S):  # scenes not started keep their start
                m = model.select(s) if batched else model
                e, g = m.energy_and_grad(q0[s])
                with torch.no_grad():
                    energies = {k: v.detach() for k, v in m.energies(q0[s]).items()}
                done.append(Result(q=q0[s].detach().clone(), energy=e, energies=energies, grad_rms=grad_rms(g),
                                   converged=torch.tensor(False), iterations=torch.tensor(0), evaluations=1,
                                   wall_time=0.0, message="interrupted (KeyboardInterrupt) before this scene started",
                                   method="scipy", history=[]))
            exc.result = _stack(done, "scipy", t0)
        raise
    for r in results:  # a scene was given what was left of the batch's limit: name the limit the caller set
        if r.message.startswith("reached time_limit="):
            r.message = f"reached time_limit={limit}s (for the whole batch)"
    res = _stack(results, "scipy", t0)
    res.reasons = [r.message for r in results]  # why each scene stopped
    return res

