"""``tb.minimize``: one entry point for every method, and the ``auto`` rules.

Every method stops on the gradient RMS over all angles ``<= gtol``
(docs/model.md, "Solvers"), never returns a non-finite state (the best finite
state seen is kept), and every converged result carries a certificate:
``min_eigenvalue`` and ``stable`` (:mod:`.certify`). ``Result.status`` is
``converged``, ``saddle`` or ``not_converged``.
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np
import torch

from .._checks import is_integer, is_real
from ..defaults import GTOL
from ..model import Model, detached
from .batched import batched_lbfgs
from .certify import certify as _certify
from .certify import escape as _escape
from .hessian import products_per_assembly
from .lbfgs import _torch_lbfgs
from .krylov import newton_krylov
from .memory import peak_rss, reset_peak
from .newton import newton
from .registry import Method, get, names, register
from .result import NonFiniteError, Result, _scene, _stack, _unbatch
from .scipy_bridge import _scipy, _scipy_batch


def _batched_one(model, q0, **kw):
    return _unbatch(batched_lbfgs(model, q0[None], **kw))


register(Method("newton", newton, "damped (Levenberg-Marquardt) Newton on the assembled sparse Hessian, "
                "factored directly", ("memory_limit",)))
register(Method("lbfgs", _torch_lbfgs, "torch.optim.LBFGS with a strong-Wolfe line search"))
register(Method("scipy", _scipy, "SciPy's L-BFGS-B through the torch bridge", ("coordinates",)))
register(Method("batched", _batched_one, "the batched L-BFGS (Armijo backtracking), also for one scene"))
register(Method("newton_krylov", newton_krylov, "trust-region Newton-Krylov: Steihaug CG on Hessian-vector "
                "products, per-filament block preconditioner; no matrix assembled", ("memory_limit",)))

METHODS = names()
COORDINATES = ("edges", "joints")
MAX_ESCAPES = 3


def _number(name, v, *, integer=False, what=None):
    """``v`` as a float (an int with ``integer``); numpy scalars pass, bools do not."""
    if integer:
        if not is_integer(v):
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
        return int(v)
    if not is_real(v):
        raise TypeError(f"{name} must be {what or 'a number'}, got {v!r}")
    return float(v)


def minimize(model: Model, q0, method: str = "auto", gtol: float = GTOL, max_iter: int = 10000,
             time_limit: float | None = None, history_size: int = 10, callback: Callable | None = None,
             on_nonfinite: str = "raise", coordinates: str = "edges", certify: bool = True,
             escape: bool = True, implicit: bool = False, memory_limit: float | None = None) -> Result:
    """Minimise ``model.energy`` from ``q0``.

    Args:
        model: the :class:`Model`.
        q0: (2, F, n) for one scene, or (S, 2, F, n) for a batch.
        method: ``"auto"`` (default: the rules of :func:`auto_plan`, measured
            in experiments/benchmarks/README.md and docs/solvers.md),
            ``"newton_krylov"`` (trust-region Newton-Krylov on Hessian-vector
            products, :mod:`torchbundle.solvers.krylov`: cost per step about
            linear in the unknowns, for large bundles),
            ``"newton"`` (damped Newton on
            the exact sparse Hessian, :mod:`torchbundle.solvers.newton`),
            ``"lbfgs"`` (torch.optim.LBFGS with strong Wolfe line search;
            a batch is solved by the batched L-BFGS), ``"scipy"`` (SciPy
            L-BFGS-B through :func:`scipy_objective`; a batch scene by scene),
            or ``"batched"`` (the batched L-BFGS, also for one scene).
        gtol: converged when the gradient RMS over all angles is ``≤ gtol``.
        max_iter: iteration limit (per scene).
        time_limit: wall-clock limit in seconds; the best state so far is
            returned, marked not converged. Default: none. For a batch it
            bounds the whole batch, not each scene. It covers the
            certificate too: one cut short leaves ``stable`` None and the
            status ``converged_uncertified``.
        memory_limit: resident bytes the process may reach (``newton_krylov``
            and ``auto`` on large scenes): the solve stops, not converged,
            with a message naming the limit, before the system would kill
            it. Default: what the process holds plus 90% of the machine's
            available memory; ``0`` for none. ``res.peak_memory`` reports the
            run's peak resident memory (bytes).
        history_size: L-BFGS memory.
        callback: called with an :class:`IterationInfo` after each iteration.
        on_nonfinite: ``"raise"`` raises :class:`NonFiniteError` (carrying the
            last finite state) when the start is non-finite or no finite
            progress is possible; ``"return"`` returns that state, not converged.
        coordinates: the variables L-BFGS works in (``method="scipy"`` only).
            ``"edges"`` (default): the angles ``q`` of docs/model.md §1.
            ``"joints"``: the turn at each joint, ``z_k = q_k - q_{k-1}``
            (:func:`edges_to_joints`). Bending is then diagonal in the
            variables, so on bending-dominated problems (single filaments,
            the elastica) the evaluations no longer grow with ``n``: for the
            pinned column at 1.1 P_cr, 131 and 171 against 317 and 601 at
            n = 64 and 128 (median of ten random starts), no gain at n <= 32
            (experiments/benchmarks/README.md, sections 4 and 6). On a bundle,
            where springs, non-overlap and the clamp couple the angles, it is
            slower (3.5x the evaluations on the 5x15 bundle), so it is not the
            default. A stiff end penalty (``Pinned(c3)`` with large ``c3``)
            weakens the gain. The energy and the convergence test (the RMS
            of ``dE/dq``) are the same in both, but the path is not: from
            one start the two may reach different minima (from a first-mode
            start of the pinned column at 2-9.3 P_cr, joints reached the
            inverted state in 5 of 8 runs).
        certify: compute the certificate (:mod:`torchbundle.solvers.certify`):
            ``min_eigenvalue`` and ``stable`` of each converged result.
        escape: a converged state that the certificate finds to be a saddle
            is pushed along its negative-curvature direction and solved
            again (at most three times); ``escape=False`` returns the saddle,
            with ``stable=False`` and ``status == "saddle"``.
        implicit: return ``res.q`` joined to the autograd graph of the
            model's coefficients that require grad (:func:`torchbundle.implicit.attach`):
            the solve runs on a detached copy, the result must be a certified
            minimum (else :class:`~torchbundle.implicit.NotAMinimumError`), and
            any function of ``res.q`` can then call ``.backward()``.

    Returns:
        :class:`Result`.
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if on_nonfinite not in ("raise", "return"):
        raise ValueError(f"on_nonfinite must be 'raise' or 'return', got {on_nonfinite!r}")
    gtol = _number("gtol", gtol)
    if not (gtol > 0 and math.isfinite(gtol)):
        raise ValueError(f"gtol must be a positive number, got {gtol!r}")
    max_iter = _number("max_iter", max_iter, integer=True)
    if max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if time_limit is not None:
        time_limit = _number("time_limit", time_limit, what="a number of seconds or None")
        if not time_limit > 0:
            raise ValueError(f"time_limit must be positive seconds or None, got {time_limit!r}")
    history_size = _number("history_size", history_size, integer=True)
    if history_size < 1:
        raise ValueError(f"history_size must be a positive integer (the L-BFGS memory; 10 is typical), "
                         f"got {history_size!r}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable (it gets an IterationInfo), got {type(callback).__name__}")
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
    if coordinates != "edges" and method != "scipy":
        raise ValueError(f"coordinates={coordinates!r} is supported by method='scipy' only, got method={method!r}")
    if memory_limit is not None:
        memory_limit = _number("memory_limit", memory_limit, what="a number of bytes or None")
        if not memory_limit >= 0:
            raise ValueError(f"memory_limit must be >= 0 bytes (0: none) or None, got {memory_limit!r}")
    for name, flag in (("certify", certify), ("escape", escape), ("implicit", implicit)):
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"{name} must be True or False, got {flag!r}")
    if isinstance(q0, np.ndarray):
        q0 = torch.as_tensor(np.ascontiguousarray(q0), dtype=model.dtype, device=model.device)
    model.check_state(q0)
    q0 = q0.detach().contiguous()  # any layout in (permuted strides, Fortran order): torch's LBFGS views it flat
    if q0.ndim > 4:
        raise ValueError(f"q0 must be (2, F, n) or (S, 2, F, n), got {tuple(q0.shape)}")
    if q0.ndim == 4 and q0.shape[0] == 0:
        raise ValueError("q0 is an empty batch (S = 0): give at least one scene")
    S = model.batch_size()
    if q0.ndim == 3 and S is not None:
        q0 = q0.expand((S,) + q0.shape).clone()
    if q0.ndim == 4 and S is not None and q0.shape[0] != S:
        raise ValueError(f"q0 has {q0.shape[0]} scenes but the coefficients have {S}; give q0 of shape "
                         f"({S}, 2, F, n), e.g. model.initial_state(list_of_{S}_seeds), or one (2, F, n) state")
    if implicit:
        return _implicit(model, q0, dict(method=method, gtol=gtol, max_iter=max_iter, time_limit=time_limit,
                                         history_size=history_size, callback=callback, on_nonfinite=on_nonfinite,
                                         coordinates=coordinates, certify=True, escape=escape))
    kw = dict(gtol=gtol, max_iter=max_iter, time_limit=time_limit, history_size=history_size,
              callback=callback, on_nonfinite=on_nonfinite)
    opts = dict(certify=certify, escape=escape, coordinates=coordinates, memory_limit=memory_limit)
    reset_peak()
    if q0.ndim == 4:
        return _with_peak(_batch(model, q0, method, kw, opts))
    if method == "batched":
        try:
            res = batched_lbfgs(model, q0[None], **kw)
        except (NonFiniteError, KeyboardInterrupt) as exc:
            if getattr(exc, "result", None) is not None:
                exc.result = _unbatch(exc.result)  # one scene in, one scene out
            raise
        return _with_peak(_finish_one(model, _unbatch(res), method, kw, opts, time.perf_counter() - res.wall_time))
    return _with_peak(_solve_one(model, q0, method, kw, opts))


def _with_peak(res: Result) -> Result:
    res.peak_memory = peak_rss()
    return res


# minimize(implicit=True) ends in tb.implicit's attach, a study above the
# solvers: torchbundle.implicit hands it in when imported (the package imports
# it), so that the solvers never import upward (tests/test_layers.py).
_ATTACH: Callable[[Model, Result], Result] | None = None


def use_attach(fn: Callable[[Model, Result], Result]) -> None:
    """Set what ``minimize(implicit=True)`` does with the solve of a detached
    copy: ``fn(model, res)`` checks the certificate and joins ``res.q`` to the
    coefficients' graph (:mod:`torchbundle.implicit` passes its own)."""
    global _ATTACH
    _ATTACH = fn


def _implicit(model, q0, kw) -> Result:
    """``implicit=True``: solve a detached copy, then attach (:func:`use_attach`)."""
    if _ATTACH is None:
        raise RuntimeError("minimize(implicit=True) needs torchbundle.implicit, which has not been imported")
    return _ATTACH(model, minimize(detached(model), q0, **kw))


# -- auto -------------------------------------------------------------------
# A Newton step on the assembled Hessian costs its assembly (colours x 2n
# products of N numbers) and its factorisation; a Newton-Krylov step costs
# ~10-50 products and no matrix. The crossover, measured in docs/solvers.md
# ("auto"): single filaments up to n ~ 64-128 favour the assembled Newton,
# every bundle of the thesis Newton-Krylov.
NEWTON_WORK = 50_000  # products x unknowns of one assembly: below it, the assembled Newton


def auto_plan(model: Model, gtol: float) -> list[tuple[str, float]]:
    """The stages ``auto`` runs for one scene of ``model``: ``[(method, gtol)]``.

    ``work`` = products x unknowns of one Hessian assembly. ``[("newton", gtol)]``
    when ``work <= NEWTON_WORK`` (single filaments up to n ~ 110),
    ``[("newton_krylov", gtol)]`` otherwise: its cost per step grows linearly
    with the unknowns and it never forms a matrix."""
    one = model if model.batch_size() is None else model.select(0)
    work = products_per_assembly(one) * 2 * one.lattice.num_filaments * one.lattice.n
    return [("newton", gtol)] if work <= NEWTON_WORK else [("newton_krylov", gtol)]


def _run(model, q0, method, kw, opts) -> Result:
    m = get(method)
    return m.solve(model, q0, **kw, **{k: opts[k] for k in m.options})


def _remaining(kw, t0):
    if kw["time_limit"] is None:
        return None
    return max(kw["time_limit"] - (time.perf_counter() - t0), 1e-3)


def _run_plan(model, q, plan, kw, opts, t0, stages) -> Result:
    res, evals, iters, history = None, 0, 0, []
    for method, tol in plan:
        if res is not None and bool(res.converged) and float(res.grad_rms) <= tol:
            continue
        if res is not None and "time_limit" in res.message:
            break
        r = _run(model, q, method, {**kw, "gtol": tol, "time_limit": _remaining(kw, t0)}, opts)
        stages.append(method)
        evals += r.evaluations
        iters += int(r.iterations)
        history += list(r.history)
        q, res = r.q, r
    res.evaluations, res.iterations, res.history = evals, torch.tensor(iters), history
    return res


def _solve_one(model, q0, method, kw, opts) -> Result:
    t0 = time.perf_counter()
    plan = auto_plan(model, kw["gtol"]) if method == "auto" else [(method, kw["gtol"])]
    stages: list = []
    res = _run_plan(model, q0, plan, kw, opts, t0, stages)
    res.stages = stages
    return _finish_one(model, res, method, kw, opts, t0, plan)


def _finish_one(model, res, method, kw, opts, t0, plan=None) -> Result:
    """Certify a one-scene result, escaping saddles (``opts``), and set its method and time."""
    plan = plan or [(method, kw["gtol"])]
    stages = list(res.stages) or [method]
    deadline = None if kw["time_limit"] is None else t0 + kw["time_limit"]
    if opts["certify"] and bool(res.converged):
        asm = getattr(res, "_assembler", None)
        try:
            cert = _certify(model, res.q, assembler=asm, preconditioner=getattr(res, "_preconditioner", None),
                            deadline=deadline)
        except TimeoutError:
            return _uncertified(res, stages + ["certify"], method, t0, kw["time_limit"])
        stages.append("certify")
        if cert.stable is None:
            return _uncertified(res, stages, method, t0, None, cert.how)
        escapes = 0
        while not cert.stable and opts["escape"] and escapes < MAX_ESCAPES:
            if kw["time_limit"] is not None and time.perf_counter() - t0 > kw["time_limit"]:
                break
            q1 = _escape(model, res.q, cert)
            if q1 is None:
                break
            escapes += 1
            stages.append("escape")
            sub: list = []
            r = _run_plan(model, q1, plan, kw, opts, t0, sub)
            stages += sub
            r.evaluations += res.evaluations
            r.iterations = r.iterations + res.iterations
            res = r
            if not bool(res.converged):
                break
            try:
                cert = _certify(model, res.q, assembler=getattr(res, "_assembler", asm), v0=cert.vector,
                                preconditioner=getattr(res, "_preconditioner", None), deadline=deadline)
            except TimeoutError:
                return _uncertified(res, stages + ["certify"], method, t0, kw["time_limit"])
            stages.append("certify")
            if cert.stable is None:
                return _uncertified(res, stages, method, t0, None, cert.how)
        if bool(res.converged):
            res.min_eigenvalue = torch.tensor(cert.min_eigenvalue, dtype=torch.float64)
            res.stable = torch.tensor(bool(cert.stable))
            if not cert.stable:
                why = ("escape=False" if not opts["escape"] else
                       f"no lower state found along it after {escapes} escape(s)")
                res.message += (f"; a saddle: the lowest Hessian eigenvalue is {cert.min_eigenvalue:.3e} "
                                f"< -{cert.tol:.1e} ({why})")
        else:
            res.stable = torch.tensor(False)
    elif opts["certify"]:
        res.stable = torch.tensor(False)
    res.stages = stages
    res.method = method
    res.wall_time = time.perf_counter() - t0
    return res


def _uncertified(res, stages, method, t0, time_limit, how=None) -> Result:
    """A converged solve whose certificate the time limit cut short, or that could not decide:
    ``stable`` None, status ``converged_uncertified``, and the message says why."""
    res.stable = None
    res.min_eigenvalue = None
    res.message += (f"; not certified: time_limit={time_limit}s reached during the certificate" if how is None
                    else f"; not certified: {how}")
    res.stages = stages
    res.method = method
    res.wall_time = time.perf_counter() - t0
    return res


def _batch(model, q0, method, kw, opts) -> Result:
    """S scenes: L-BFGS stages batched, Newton stages and certificates scene by scene."""
    t0 = time.perf_counter()
    S = q0.shape[0]
    per_scene = model.batch_size() is not None
    models = [model.select(s) if per_scene else model for s in range(S)]
    plan = auto_plan(models[0], kw["gtol"]) if method == "auto" else [(method, kw["gtol"])]
    first, tol0 = plan[0]
    if first in ("lbfgs", "batched"):
        res = batched_lbfgs(model, q0, **{**kw, "gtol": tol0})
        done = [_unbatch_scene(res, s) for s in range(S)]
        for r in done:
            r.stages = ["batched"]
        rest = plan[1:]
    elif first == "scipy":
        res = _scipy_batch(model, q0, coordinates=opts["coordinates"], **{**kw, "gtol": tol0})
        done = [_unbatch_scene(res, s) for s in range(S)]
        for r in done:
            r.stages = ["scipy"]
        rest = plan[1:]
    else:
        done, rest = [None] * S, plan
    out = []
    for s in range(S):
        r = done[s]
        t_s = time.perf_counter()
        if rest:
            stages = list(r.stages) if r is not None else []
            q = q0[s] if r is None else r.q
            r2 = _run_plan(models[s], q, rest, kw, opts, t0, stages)
            if r is not None:
                r2.evaluations += r.evaluations
                r2.iterations = r2.iterations + r.iterations
            r2.stages = stages
            r = r2
        r = _finish_one(models[s], r, method, kw, opts, t_s, plan)
        out.append(r)
    res = _stack(out, method, t0)
    res.stages = [r.stages for r in out]
    res.reasons = [r.message for r in out]  # why each scene stopped
    return res


def _unbatch_scene(res: Result, s: int) -> Result:
    return _scene(res, s, _scene_message(res, s))


def _scene_message(res, s):
    reasons = getattr(res, "reasons", None)
    return reasons[s] if reasons else res.message
