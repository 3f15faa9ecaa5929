"""Book-keeping shared by the single-scene solvers: the tracker of the best
finite state, the value a line search sees for a non-finite trial, and the
assembly of a :class:`~torchbundle.solvers.result.Result` at the end."""
from __future__ import annotations

import math
import time

import numpy as np
import torch

from .result import NonFiniteError, Result, grad_rms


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
        self.noise = 0.0  # the energy's float resolution, once a solver sets it (:meth:`set_noise`)
        self.low_e = math.inf
        self.best_gg = math.inf

    def set_noise(self, noise: float) -> None:
        """From now on, energies within ``noise`` of the lowest one seen
        count as equal, and among them the state with the smallest gradient
        is the best. Near a float32 minimum the energy stops resolving
        states (its rounding is larger than its changes) while the gradient
        still does; without this the best state would be whichever rounding
        came out lowest, with a gradient far above the one reached."""
        self.noise = float(noise)
        self.low_e = self.best_e
        self.best_gg = math.inf if self.best_g is None else float((self.best_g.double() ** 2).sum())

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
            if self.noise > 0:
                gg = float((g.detach().double() ** 2).sum())
                self.low_e = min(self.low_e, ef)
                better = self.best_e > self.low_e + self.noise or (ef <= self.low_e + self.noise and gg < self.best_gg)
                if better:
                    self.best_gg = gg
            else:
                better = ef <= self.best_e
            if better:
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
    the float64 arrays SciPy passes and become tensors only when read: for a
    small model (one compiled filament) the half-dozen tensor operations per
    evaluation of :meth:`_Tracker.record` were a large part of the solve
    (experiments/benchmarks/README.md, section 6)."""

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



def accepted_step(e0: float, e1: float, g1: torch.Tensor, g_norm: float, pred: float, dtype) -> float | None:
    """The trust-region test of the Newton methods: the ratio of actual to
    predicted decrease when a trial step from energy ``e0`` (gradient norm
    ``g_norm``) to ``e1`` (gradient ``g1``) is taken, else None.

    Taken when the energy falls by at least a tenth of the quadratic model's
    prediction ``pred``; where that prediction is below the energy's
    rounding (``100 eps (|E| + 1)``: float32 near a minimum) the energy
    cannot judge the step, and the gradient does (taken when its norm falls,
    ratio 1)."""
    if not (math.isfinite(e1) and bool(torch.isfinite(g1).all())) or not pred > 0:
        return None
    noise = 100 * torch.finfo(dtype).eps * (abs(e0) + 1.0)
    decrease = e0 - e1
    if decrease >= 0.1 * pred or (pred < noise and decrease > -noise and float(g1.norm()) < g_norm):
        return decrease / pred if pred > noise else 1.0
    return None
