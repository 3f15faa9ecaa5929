"""Energy minimisation (MODEL.md §5): torch L-BFGS, SciPy L-BFGS-B, and a
batched L-BFGS with one history, step length and convergence test per scene.

All stop on the gradient RMS over all angles ``≤ gtol``. None of them ever
returns a non-finite state: the best finite state seen is kept.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from .model import Model

METHODS = ("lbfgs", "scipy", "batched")
COORDINATES = ("edges", "joints")


@dataclass
class IterationInfo:
    """Passed to a ``callback`` after each iteration (batched: per batch step)."""

    iteration: int
    energy: float | torch.Tensor
    grad_rms: float | torch.Tensor
    elapsed: float
    evaluations: int


@dataclass
class Result:
    """The outcome of :func:`minimize`. For a batch of S scenes, ``q`` is
    (S, 2, F, n) and ``energy``, ``grad_rms``, ``converged``, ``iterations``
    are (S,) tensors; ``energies`` maps names to (S,) tensors."""

    q: torch.Tensor
    energy: torch.Tensor
    energies: dict
    grad_rms: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor
    evaluations: int
    wall_time: float
    message: str
    method: str
    history: list = field(default_factory=list)

    # SciPy OptimizeResult names, for users of the bridge.
    @property
    def x(self):
        return self.q

    @property
    def fun(self):
        return self.energy

    @property
    def success(self):
        return self.converged

    @property
    def nit(self):
        return self.iterations

    @property
    def nfev(self):
        return self.evaluations

    def __repr__(self) -> str:
        def fmt(v):
            if isinstance(v, torch.Tensor) and v.numel() == 1:
                return str(bool(v)) if v.dtype == torch.bool else f"{v.item():.10g}"
            return (
                f"<{tuple(v.shape)}>" if isinstance(v, torch.Tensor) else repr(v))
        return (f"Result(method={self.method!r}, energy={fmt(self.energy)}, grad_rms={fmt(self.grad_rms)}, "
                f"converged={fmt(self.converged)}, iterations={fmt(self.iterations)}, "
                f"evaluations={self.evaluations}, wall_time={self.wall_time:.3g}s, message={self.message!r})")


class NonFiniteError(FloatingPointError):
    """The energy or gradient became non-finite at the starting state, or the
    solver could make no finite progress. ``.result`` holds the last finite state."""

    def __init__(self, message: str, result: Result | None = None):
        super().__init__(message)
        self.result = result


def grad_rms(g: torch.Tensor) -> torch.Tensor:
    """RMS of the gradient over all angles of each scene, (...)."""
    return torch.sqrt((g * g).mean(dim=(-1, -2, -3)))


class _Converged(Exception):
    pass


class _Stalled(Exception):
    pass


class _Tracker:
    """Records evaluations of one scene: the best finite state, convergence."""

    def __init__(self, gtol: float, time_limit: float | None, t0: float):
        self.gtol, self.time_limit, self.t0 = gtol, time_limit, t0
        self.best_q = None
        self.best_e = math.inf
        self.best_g = None
        self.evals = 0
        self.nonfinite = 0
        self.last_nonfinite = 0  # the evaluation number of the latest non-finite one
        self.timed_out = False

    def reject(self) -> None:
        """Count a non-finite evaluation; its state is never stored."""
        self.evals += 1
        self.nonfinite += 1
        self.last_nonfinite = self.evals
        if self.time_limit is not None and time.perf_counter() - self.t0 > self.time_limit:
            self.timed_out = True
            raise _Converged

    @property
    def blocked(self) -> bool:
        """A solve that stops with a non-finite evaluation among its last 20
        was stopped by a region where the energy or gradient is not finite."""
        return self.last_nonfinite > 0 and self.evals - self.last_nonfinite < 20

    def record(self, q: torch.Tensor, e: torch.Tensor, g: torch.Tensor) -> None:
        self.evals += 1
        ef = float(e.detach())
        if math.isfinite(ef) and bool(torch.isfinite(g).all()):
            if ef <= self.best_e:
                self.best_q, self.best_e, self.best_g = q.detach().clone(), ef, g.detach().clone()
            if float(grad_rms(g)) <= self.gtol:
                self.best_q, self.best_e, self.best_g = q.detach().clone(), ef, g.detach().clone()
                raise _Converged
        else:
            self.nonfinite += 1
            self.last_nonfinite = self.evals
        if self.time_limit is not None and time.perf_counter() - self.t0 > self.time_limit:
            self.timed_out = True
            raise _Converged


class _ArrayTracker(_Tracker):
    """The SciPy bridge's :class:`_Tracker`: the best state and gradient stay
    the float64 arrays SciPy passes and become tensors only when read. For a
    small model (one compiled filament, ~80 µs an evaluation) the half-dozen
    tensor operations per evaluation of :meth:`_Tracker.record` were a third
    of the solve."""

    def __init__(self, gtol: float, time_limit: float | None, t0: float, shape, dtype, device):
        self._shape, self._dtype, self._device = tuple(shape), dtype, device
        self._x = self._g = None
        super().__init__(gtol, time_limit, t0)
        self._gg_max = gtol * gtol * math.prod(self._shape)  # RMS <= gtol  <=>  g·g <= gtol² N

    def _tensor(self, a):
        return None if a is None else torch.as_tensor(a.reshape(self._shape), dtype=self._dtype, device=self._device)

    def _array(self, t):
        return None if t is None else t.detach().cpu().numpy().astype(np.float64).ravel()

    best_q = property(lambda self: self._tensor(self._x), lambda self, v: setattr(self, "_x", self._array(v)))
    best_g = property(lambda self: self._tensor(self._g), lambda self, v: setattr(self, "_g", self._array(v)))

    @property
    def best_x(self) -> np.ndarray | None:
        return self._x

    def record_array(self, x: np.ndarray, f: float, g: np.ndarray) -> None:
        """As :meth:`_Tracker.record`, for a finite ``f`` and ``g`` (the caller rejects the rest)."""
        self.evals += 1
        converged = float(g @ g) <= self._gg_max
        if f <= self.best_e or converged:
            # copies: SciPy owns x, and g is handed to it
            self._x, self.best_e, self._g = np.array(x, dtype=np.float64), f, np.array(g)
        if converged:
            raise _Converged
        if self.time_limit is not None and time.perf_counter() - self.t0 > self.time_limit:
            self.timed_out = True
            raise _Converged


def _backoff_value(tracker: _Tracker, huge: float) -> float:
    """The value a line search sees for a non-finite trial: above every energy
    seen, but moderate, so that its interpolation shrinks the step sensibly
    (a value near the float maximum made L-BFGS-B give up at once)."""
    if tracker.best_q is None:
        return huge
    return tracker.best_e + 1e3 * (abs(tracker.best_e) + 1.0)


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


def minimize(model: Model, q0, method: str = "lbfgs", gtol: float = 1e-5, max_iter: int = 10000,
             time_limit: float | None = None, history_size: int = 10, callback: Callable | None = None,
             on_nonfinite: str = "raise", coordinates: str = "edges") -> Result:
    """Minimise ``model.energy`` from ``q0``.

    Args:
        model: the :class:`Model`.
        q0: (2, F, n) for one scene, or (S, 2, F, n) for a batch.
        method: ``"lbfgs"`` (torch.optim.LBFGS with strong Wolfe line search;
            a batch is solved by the batched L-BFGS), ``"scipy"`` (SciPy
            L-BFGS-B through :func:`scipy_objective`; a batch scene by scene),
            or ``"batched"`` (the batched L-BFGS, also for one scene).
        gtol: converged when the gradient RMS over all angles is ``≤ gtol``.
        max_iter: iteration limit (per scene).
        time_limit: wall-clock limit in seconds; the best state so far is
            returned, marked not converged.
        history_size: L-BFGS memory.
        callback: called with an :class:`IterationInfo` after each iteration.
        on_nonfinite: ``"raise"`` raises :class:`NonFiniteError` (carrying the
            last finite state) when the start is non-finite or no finite
            progress is possible; ``"return"`` returns that state, not converged.
        coordinates: the variables L-BFGS works in (``method="scipy"`` only).
            ``"edges"`` (default): the angles ``q`` of MODEL.md §1.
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
            weakens the gain. The minimum, the result and the convergence test (the RMS
            of ``dE/dq``) are the same in both.

    Returns:
        :class:`Result`.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    if on_nonfinite not in ("raise", "return"):
        raise ValueError(f"on_nonfinite must be 'raise' or 'return', got {on_nonfinite!r}")
    if not (isinstance(gtol, (int, float)) and gtol > 0 and math.isfinite(gtol)):
        raise ValueError(f"gtol must be a positive number, got {gtol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    if time_limit is not None and (isinstance(time_limit, bool) or not isinstance(time_limit, (int, float))):
        raise TypeError(f"time_limit must be a number of seconds or None, got {time_limit!r}")
    if time_limit is not None and not (time_limit > 0):
        raise ValueError(f"time_limit must be positive seconds or None, got {time_limit!r}")
    if isinstance(history_size, bool) or not isinstance(history_size, int) or history_size < 1:
        raise ValueError(f"history_size must be a positive integer (the L-BFGS memory; 10 is typical), "
                         f"got {history_size!r}")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable (it gets an IterationInfo), got {type(callback).__name__}")
    if coordinates not in COORDINATES:
        raise ValueError(f"coordinates must be one of {COORDINATES}, got {coordinates!r}")
    if coordinates != "edges" and method != "scipy":
        raise ValueError(f"coordinates={coordinates!r} is supported by method='scipy' only, got method={method!r}")
    if isinstance(q0, np.ndarray):
        q0 = torch.as_tensor(q0, dtype=model.dtype, device=model.device)
    model.check_state(q0)
    if q0.ndim > 4:
        raise ValueError(f"q0 must be (2, F, n) or (S, 2, F, n), got {tuple(q0.shape)}")
    S = model.batch_size()
    if q0.ndim == 3 and S is not None:
        q0 = q0.expand((S,) + q0.shape).clone()
    if q0.ndim == 4 and S is not None and q0.shape[0] != S:
        raise ValueError(f"q0 has {q0.shape[0]} scenes but the coefficients have {S}; give q0 of shape "
                         f"({S}, 2, F, n), e.g. model.initial_state(list_of_{S}_seeds), or one (2, F, n) state")
    kw = dict(gtol=gtol, max_iter=max_iter, time_limit=time_limit, history_size=history_size,
              callback=callback, on_nonfinite=on_nonfinite)
    if q0.ndim == 4 or method == "batched":
        if method == "scipy":
            return _scipy_batch(model, q0, coordinates=coordinates, **kw)
        from .batched import batched_lbfgs
        batched = q0.ndim == 4
        try:
            res = batched_lbfgs(model, q0 if batched else q0[None], **kw)
        except (NonFiniteError, KeyboardInterrupt) as exc:
            if not batched and getattr(exc, "result", None) is not None:
                exc.result = _unbatch(exc.result)  # one scene in, one scene out
            raise
        return res if batched else _unbatch(res)
    if method == "scipy":
        return _scipy(model, q0, coordinates=coordinates, **kw)
    return _torch_lbfgs(model, q0, **kw)


def _finish(model, tracker: _Tracker, q0, converged, iterations, t0, message, method, history, on_nonfinite,
            hit_max_iter=False):
    if tracker.best_q is None:
        res = Result(q=q0.detach().clone(), energy=torch.tensor(math.nan), energies={}, grad_rms=torch.tensor(math.nan),
                     converged=torch.tensor(False), iterations=torch.tensor(iterations), evaluations=tracker.evals,
                     wall_time=time.perf_counter() - t0,
                     message="the energy or its gradient is not finite at the initial state", method=method,
                     history=history)
        if on_nonfinite == "raise":
            raise NonFiniteError(res.message + " (check the loads and the state q0)", res)
        return res
    q = tracker.best_q
    blocked = not converged and not tracker.timed_out and not hit_max_iter and tracker.blocked
    if blocked:
        message = (f"stopped: trial steps beyond the best state gave a non-finite energy or gradient "
                   f"({tracker.nonfinite} of {tracker.evals} evaluations rejected); the best finite state is kept. "
                   f"Check custom terms, the loads, and float32 overflow (e.g. NonOverlap c2 > 88)")
    with torch.no_grad():
        energies = {k: v.detach() for k, v in model.energies(q).items()}
    res = Result(q=q, energy=torch.tensor(tracker.best_e, dtype=model.dtype), energies=energies,
                 grad_rms=grad_rms(tracker.best_g).detach(), converged=torch.tensor(bool(converged)),
                 iterations=torch.tensor(iterations), evaluations=tracker.evals,
                 wall_time=time.perf_counter() - t0, message=message, method=method, history=history)
    if blocked and on_nonfinite == "raise":
        raise NonFiniteError(message + " (the result is in .result)", res)
    return res


def _attach_partial(exc: BaseException, model, tracker: _Tracker, q0, iterations, t0, method, history) -> None:
    """Ctrl-C still stops the caller (a sweep stops too), but the best state
    so far rides along on the exception as ``exc.result``."""
    if tracker.best_q is not None:
        exc.result = _finish(model, tracker, q0, False, iterations, t0, "interrupted (KeyboardInterrupt)", method,
                             history, "return", hit_max_iter=True)


def _torch_lbfgs(model, q0, *, gtol, max_iter, time_limit, history_size, callback, on_nonfinite):
    t0 = time.perf_counter()
    tracker = _Tracker(gtol, time_limit, t0)
    param = torch.nn.Parameter(q0.detach().clone())
    # torch's own tolerances are disabled (its test is max-abs, MODEL.md §5
    # asks for RMS): convergence, stalls and time limits are caught in the closure.
    def make_opt(iters):
        return torch.optim.LBFGS([param], lr=1, max_iter=iters, max_eval=3 * iters + 25, tolerance_grad=0.0,
                                 tolerance_change=0.0, history_size=history_size, line_search_fn="strong_wolfe")

    opt = make_opt(max_iter)
    history: list = []
    huge = torch.tensor(torch.finfo(param.dtype).max / 4, dtype=param.dtype)
    stall = {"best": math.inf, "since": 0}
    before = {"iters": 0}  # iterations of earlier runs, before a restart

    def n_iter():
        return before["iters"] + (opt.state[param].get("n_iter", 0) if param in opt.state else 0)

    def closure():
        opt.zero_grad()
        e = model.energy(param)
        if not torch.isfinite(e):
            # A line-search trial left the finite region: a huge finite value
            # makes it backtrack. The state is never stored.
            tracker.reject()
            param.grad = torch.zeros_like(param)
            stall["since"] += 1
            if tracker.best_q is None or stall["since"] > 100:
                raise _Stalled
            return torch.tensor(_backoff_value(tracker, float(huge)), dtype=param.dtype)
        e.backward()
        it = n_iter()
        tracker.record(param, e, param.grad)
        if len(history) < it:
            history.append(tracker.best_e)
            if callback is not None:
                callback(IterationInfo(it, tracker.best_e, float(grad_rms(tracker.best_g)), time.perf_counter() - t0,
                                       tracker.evals))
        if tracker.best_e < stall["best"] - 1e-15 * abs(stall["best"] if math.isfinite(stall["best"]) else 0):
            stall["best"], stall["since"] = tracker.best_e, 0
        else:
            stall["since"] += 1
            if stall["since"] > 100:
                raise _Stalled
        return e

    converged = False
    try:
        for restart in range(3):
            e_start = tracker.best_e
            try:
                opt.step(closure)
                message = (f"reached max_iter={max_iter} (gradient RMS above gtol)" if n_iter() >= max_iter
                           else "stopped: the line search could make no progress (gradient RMS above gtol)")
            except _Converged:
                converged = not tracker.timed_out
                message = "converged: gradient RMS <= gtol" if converged else f"reached time_limit={time_limit}s"
                break
            except _Stalled:
                message = "stopped: no decrease in 100 evaluations (gradient RMS above gtol)"
            # A curvature pair from where the gradient was huge (a start near a
            # fold: 1e20) leaves torch's L-BFGS taking steps too small to lower the
            # energy. Restart from the best state with an empty memory, while that helps.
            if (tracker.best_q is None or tracker.blocked or n_iter() >= max_iter or restart == 2
                    or not tracker.best_e < e_start):
                break
            before["iters"] = n_iter()
            with torch.no_grad():
                param.copy_(tracker.best_q)
            opt = make_opt(max_iter - before["iters"])
            stall["best"], stall["since"] = tracker.best_e, 0
    except KeyboardInterrupt as exc:
        _attach_partial(exc, model, tracker, q0, n_iter(), t0, "lbfgs", history)
        raise
    if tracker.best_q is not None:
        history.append(tracker.best_e)
    return _finish(model, tracker, q0, converged, n_iter(), t0, message, "lbfgs", history, on_nonfinite,
                   hit_max_iter=n_iter() >= max_iter)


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
        tracker.record_array(x, f, g)  # the state and dE/dq: the convergence test is MODEL.md's in both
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
    return _finish(model, tracker, q0, converged, it[0], t0, message, "scipy", history, on_nonfinite,
                   hit_max_iter=it[0] >= max_iter)


def _stack(results: list[Result], method: str, t0: float) -> Result:
    keys = results[0].energies.keys()
    return Result(q=torch.stack([r.q for r in results]), energy=torch.stack([r.energy for r in results]),
                  energies={k: torch.stack([r.energies[k] for r in results]) for k in keys},
                  grad_rms=torch.stack([r.grad_rms for r in results]),
                  converged=torch.stack([r.converged for r in results]),
                  iterations=torch.stack([r.iterations for r in results]),
                  evaluations=sum(r.evaluations for r in results), wall_time=time.perf_counter() - t0,
                  message="; ".join(sorted({r.message for r in results})), method=method,
                  history=[r.history for r in results])


def _scipy_batch(model, q0, **kw):
    t0 = time.perf_counter()
    S = q0.shape[0]
    batched = model.batch_size() is not None
    results = []
    try:
        for s in range(S):
            results.append(_scipy(model.select(s) if batched else model, q0[s], **kw))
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
    return _stack(results, "scipy", t0)


def _unbatch(res: Result) -> Result:
    return Result(q=res.q[0], energy=res.energy[0], energies={k: v[0] for k, v in res.energies.items()},
                  grad_rms=res.grad_rms[0], converged=res.converged[0], iterations=res.iterations[0],
                  evaluations=res.evaluations, wall_time=res.wall_time, message=res.message, method=res.method,
                  history=res.history[0])
