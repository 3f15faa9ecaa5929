"""The types every solver returns: :class:`Result`, :class:`IterationInfo`,
:class:`NonFiniteError`, and the convergence measure :func:`grad_rms`.

This module is the bottom of ``torchbundle.solvers``: it imports no solver,
so every method (and the dispatcher) can import it without a circle.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch

STATUSES = ("converged", "not_converged", "saddle", "converged_uncertified")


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
    # The certificate (torchbundle.solvers.certify): the lowest Hessian
    # eigenvalue at q, and whether q is a local minimum (converged and that
    # eigenvalue above -tol). None when the solve was not certified.
    min_eigenvalue: torch.Tensor | None = None
    stable: torch.Tensor | None = None
    # What the solve did beyond its method's iterations, in order: a polish,
    # a saddle escape (e.g. ["lbfgs", "newton", "certify", "escape", "newton"]).
    stages: list = field(default_factory=list)
    # Peak resident memory of the process during the solve, bytes (None where unknown).
    peak_memory: int | None = None

    @property
    def status(self):
        """``"converged"`` (gradient RMS <= gtol and a certified minimum),
        ``"saddle"`` (converged, but the certificate found a negative Hessian
        eigenvalue), ``"converged_uncertified"`` (gradient RMS <= gtol, no
        certificate: ``certify=False``, or the time limit cut it short) or
        ``"not_converged"``; a list of these for a batch."""
        conv = self.converged.reshape(-1).tolist()
        stab = [None] * len(conv) if self.stable is None else self.stable.reshape(-1).tolist()
        out = ["not_converged" if not c else "saddle" if s is False else "converged_uncertified" if s is None
               else "converged" for c, s in zip(conv, stab)]
        return out if self.converged.ndim else out[0]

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
                f"converged={fmt(self.converged)}, "
                f"stable={'None' if self.stable is None else fmt(self.stable)}, "
                f"min_eigenvalue={'None' if self.min_eigenvalue is None else fmt(self.min_eigenvalue)}, iterations={fmt(self.iterations)}, "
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


def _stack(results: list[Result], method: str, t0: float) -> Result:
    """One batch :class:`Result` from per-scene results."""
    keys = results[0].energies.keys()

    def opt(name):
        vals = [getattr(r, name) for r in results]
        return None if any(v is None for v in vals) else torch.stack([torch.as_tensor(v) for v in vals])

    return Result(q=torch.stack([r.q for r in results]), energy=torch.stack([r.energy for r in results]),
                  energies={k: torch.stack([r.energies[k] for r in results]) for k in keys},
                  grad_rms=torch.stack([r.grad_rms for r in results]),
                  converged=torch.stack([r.converged for r in results]),
                  iterations=torch.stack([r.iterations for r in results]),
                  evaluations=sum(r.evaluations for r in results), wall_time=time.perf_counter() - t0,
                  message="; ".join(sorted({r.message for r in results})), method=method,
                  history=[r.history for r in results], min_eigenvalue=opt("min_eigenvalue"),
                  stable=opt("stable"), stages=[r.stages for r in results])


def _scene(res: Result, s: int, message: str | None = None) -> Result:
    """Scene ``s`` of a batch result as a one-scene result."""
    pick = lambda v: None if v is None else v[s]  # noqa: E731
    hist = res.history[s] if res.history and isinstance(res.history[0], list) else []
    stages = res.stages[s] if res.stages and isinstance(res.stages[0], list) else list(res.stages)
    return Result(q=res.q[s], energy=res.energy[s], energies={k: v[s] for k, v in res.energies.items()},
                  grad_rms=res.grad_rms[s], converged=res.converged[s], iterations=res.iterations[s],
                  evaluations=res.evaluations, wall_time=res.wall_time,
                  message=res.message if message is None else message, method=res.method, history=hist,
                  min_eigenvalue=pick(res.min_eigenvalue), stable=pick(res.stable), stages=stages)


def _unbatch(res: Result) -> Result:
    """The one scene of a batch of one."""
    return _scene(res, 0)
