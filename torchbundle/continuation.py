"""Load paths: solve a sequence of loads, each from the previous minimum (thesis 6.1.2).

The thesis restarted every simulation from random angles, so "it is not
possible to associate model outputs to one another". Here
:func:`continuation` solves an increasing (and, with ``down=True``, then a
decreasing) sequence of loads, starting each solve from the previous
minimum, and records at each step the measures and label of
:func:`~torchbundle.analysis.classify` and the lowest Hessian eigenvalues
(:func:`~torchbundle.stability.lowest_eigenvalues`). A jump (a large change of
state between two steps) or a difference between the up and down paths at
the same load (hysteresis) marks a snap, and is reported.

:func:`seed_consistency` is the thesis's own proposal for critical loads
(8.2.2): solve each load from ``S`` random initial states with the batched
solver and take the lowest load at which a given fraction of them shows a
behaviour (breakthrough, by default).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch

from ._checks import check_ints, check_number, check_reals
from .analysis.classify import Thresholds, classify
from .defaults import GTOL
from .model import Model
from .solvers import minimize


@dataclass
class Step:
    """One solved load of a path.

    load: the load; direction: ``"up"`` or ``"down"``; q: (2, F, n) or (S, 2, F, n)
    state; energy, grad_rms: floats (lists for a batch); converged: bool (list);
    label/alternating/measures: from :func:`~torchbundle.analysis.classify`
    (lists for a batch); eigenvalues: the ``eigs`` lowest Hessian eigenvalues
    (list, or list of lists), empty when ``eigs=0``; change: max node
    displacement from the previous step divided by L (per scene); jump: whether
    that change was flagged as a jump; retries: escapes from a saddle (per
    scene); stable, status: the solver's certificate (:class:`~torchbundle.Result`).
    """

    load: float
    direction: str
    q: torch.Tensor
    energy: object
    grad_rms: object
    converged: object
    label: object
    alternating: object
    measures: object
    eigenvalues: list
    change: object
    jump: object
    retries: object = 0
    wall_time: float = 0.0
    stable: object = None
    status: object = None

    def summary(self) -> dict:
        """JSON-serialisable record (everything but q)."""
        return {k: getattr(self, k) for k in ("load", "direction", "energy", "grad_rms", "converged", "stable",
                                              "status", "label", "alternating", "measures", "eigenvalues", "change",
                                              "jump", "retries", "wall_time")}


@dataclass
class ContinuationResult:
    """The outcome of :func:`continuation`.

    steps: every :class:`Step`, up then down; up / down: the two paths;
    jumps: ``[(direction, load_before, load_after, change)]`` of flagged jumps;
    hysteresis: ``[(load, difference)]`` where the up and down states differ
    by more than ``hysteresis_tol · L`` (max node distance); snaps: readable
    reports of both.
    """

    steps: list
    jumps: list = field(default_factory=list)
    hysteresis: list = field(default_factory=list)

    @property
    def up(self) -> list:
        return [s for s in self.steps if s.direction == "up"]

    @property
    def down(self) -> list:
        return [s for s in self.steps if s.direction == "down"]

    @property
    def snaps(self) -> list[str]:
        out = [f"jump on the {d} path between load {a:.6g} and {b:.6g} (node change {c:.3g} L)"
               for d, a, b, c in self.jumps]
        out += [f"hysteresis at load {p:.6g}: up and down states differ by {c:.3g} L" for p, c in self.hysteresis]
        return out

    def series(self, key: str, direction: str = "up") -> np.ndarray:
        """A measure (key of ``Step.measures``) or ``"lambda_min"`` along one path, as an array."""
        steps = self.up if direction == "up" else self.down
        if key == "lambda_min":
            return np.array([s.eigenvalues[0] if s.eigenvalues else math.nan for s in steps])
        return np.array([s.measures[key] for s in steps])

    def loads(self, direction: str = "up") -> np.ndarray:
        return np.array([s.load for s in (self.up if direction == "up" else self.down)])

    def to_dict(self) -> dict:
        return {"steps": [s.summary() for s in self.steps], "jumps": [list(j) for j in self.jumps],
                "hysteresis": [list(h) for h in self.hysteresis], "snaps": self.snaps}


def _as_list(v):
    if isinstance(v, torch.Tensor):
        return v.tolist()
    return v


def _node_change(model: Model, q1: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        d = torch.linalg.vector_norm(model.positions(q1) - model.positions(q0), dim=-1)
    return d.amax((-1, -2)) / model.lattice.length


def continuation(build: Callable[[float], Model], loads: Sequence[float], q0: torch.Tensor, *, down: bool = False,
                 method: str = "auto", gtol: float = GTOL, max_iter: int = 10000, time_limit: float | None = None,
                 eigs: int = 1, eig_method: str = "auto", escape: bool = True,
                 jump: float = 0.1, hysteresis_tol: float = 0.01,
                 thresholds: Thresholds | None = None,
                 callback: Callable[[Step], None] | None = None) -> ContinuationResult:
    """Solve ``build(load)`` for each load in turn, each from the previous minimum.

    Args:
        build: ``build(load) -> Model``.
        loads: increasing loads (at least 1).
        q0: (2, F, n) start of the first solve, or (S, 2, F, n) to follow S
            paths at once with the batched solver. An exactly straight start
            stays straight past a bifurcation (a gradient test cannot see an
            unstable equilibrium): start from ``model.initial_state(seed)`` or
            keep ``escape``.
        down: after the increasing path, solve the loads again in decreasing
            order from the last state (hysteresis check).
        method, gtol, max_iter, time_limit: passed to :func:`~torchbundle.minimize`.
        eigs: how many lowest Hessian eigenvalues to record at each step (0: none).
        eig_method: ``method`` of :func:`~torchbundle.stability.lowest_eigenvalues`.
        escape: passed to :func:`~torchbundle.minimize`: a solved state that
            its certificate finds to be a saddle is pushed along the negative
            mode and solved again (every scene of a batch too). Each step
            records ``stable`` and ``status``.
        jump: flag a step whose largest node displacement from the previous
            step exceeds ``jump · L``. Coarse load steps across a steep but
            continuous (supercritical) bifurcation are flagged too; a true
            snap also shows as hysteresis with ``down=True``.
        hysteresis_tol: flag a load whose up and down states differ by more
            than ``hysteresis_tol · L`` (largest node distance).
        thresholds: :class:`~torchbundle.analysis.Thresholds` for the labels.
        callback: called with each :class:`Step` as it is solved.

    Returns:
        :class:`ContinuationResult`.
    """
    from .stability import lowest_eigenvalues

    loads = check_reals("loads", loads)
    if not loads:
        raise ValueError("loads must hold at least one load")
    if any(b <= a for a, b in zip(loads[:-1], loads[1:])):
        raise ValueError(f"loads must be strictly increasing, got {loads}")
    if not callable(build):
        raise TypeError(f"build must be a callable load -> Model, got {type(build).__name__}")
    eigs = check_number("eigs", eigs, lambda v: v >= 0, "a non-negative integer", integer=True)
    jump = check_number("jump", jump, lambda v: v > 0, "a positive number")
    hysteresis_tol = check_number("hysteresis_tol", hysteresis_tol, lambda v: v > 0, "a positive number")
    if not isinstance(q0, torch.Tensor):
        raise TypeError(f"q0 must be a torch.Tensor (2, F, n) or (S, 2, F, n), got {type(q0).__name__}")
    batched = q0.ndim == 4
    steps: list[Step] = []
    jumps: list = []

    def solve_path(seq, direction, q):
        prev = None
        for load in seq:
            t0 = time.perf_counter()
            model = build(load)
            if not isinstance(model, Model):
                raise TypeError(f"build(load) must return a torchbundle Model, got {type(model).__name__}")
            q = q.to(model.dtype)
            res = minimize(model, q, method=method, gtol=gtol, max_iter=max_iter, time_limit=time_limit,
                           on_nonfinite="return", escape=escape)
            ev = lowest_eigenvalues(model, res.q, eigs, method=eig_method) if eigs else None
            stages = res.stages if batched else [res.stages]
            escapes = [list(st).count("escape") for st in stages]
            retries = escapes if batched else escapes[0]
            cls = classify(model, res.q, thresholds)
            change = _node_change(model, res.q, prev) if prev is not None else torch.zeros(
                res.q.shape[:-3], dtype=model.dtype)
            flag = change > jump
            st = Step(load=load, direction=direction, q=res.q.detach().clone(), energy=_as_list(res.energy),
                      grad_rms=_as_list(res.grad_rms), converged=_as_list(res.converged),
                      label=cls.labels if batched else cls.labels[0],
                      alternating=cls.alternating if batched else cls.alternating[0],
                      measures=cls.measures if batched else cls.measures[0],
                      eigenvalues=_as_list(ev.values) if ev is not None else [], change=_as_list(change),
                      jump=_as_list(flag), retries=retries, wall_time=time.perf_counter() - t0,
                      stable=None if res.stable is None else _as_list(res.stable), status=res.status)
            if prev is not None and bool(flag.any()):
                jumps.append((direction, steps[-1].load, load, float(change.max())))
            steps.append(st)
            if callback is not None:
                callback(st)
            prev = q = res.q
        return q

    q = solve_path(loads, "up", q0)
    hysteresis = []
    if down and len(loads) > 1:
        solve_path(loads[-2::-1], "down", q)
        up = {s.load: s for s in steps if s.direction == "up"}
        last = build(loads[0])
        for s in steps:
            if s.direction == "down":
                d = float(_node_change(last, s.q, up[s.load].q).max())
                if d > hysteresis_tol:
                    hysteresis.append((s.load, d))
    return ContinuationResult(steps, jumps, hysteresis)


@dataclass
class Consistency:
    """The outcome of :func:`seed_consistency`.

    loads: (M,) loads; fractions: (M,) fraction of the S seeds with ``label``;
    labels: M lists of S labels; converged: M lists of S bools;
    critical: the lowest load whose fraction reaches ``level`` (None if none
    does); level, label, seeds: as given; wall_time: seconds; lines: M lists
    of S ``[breaking lines, lines meeting the thesis's literal test]`` (the
    counts behind a breakthrough label).
    """

    loads: list
    fractions: list
    labels: list
    converged: list
    critical: float | None
    level: float
    label: str
    seeds: list
    wall_time: float
    lines: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def seed_consistency(build: Callable, loads: Sequence[float], seeds: Sequence[int], *, label: str = "breakthrough",
                     level: float = 0.5, amplitude: float = 0.05, gtol: float = GTOL, max_iter: int = 10000,
                     time_limit: float | None = None, thresholds: Thresholds | None = None,
                     all_at_once: bool = False, callback: Callable | None = None) -> Consistency:
    """Critical load by seed consistency (thesis 8.2.2).

    Each load is solved from ``S = len(seeds)`` random initial states
    (``model.initial_state(seeds, amplitude)``, docs/model.md §5) by the batched
    L-BFGS, one solve for all seeds; the fraction of seeds labelled ``label``
    by :func:`~torchbundle.analysis.classify` is recorded, and the critical
    load is the lowest load whose fraction is ``>= level``.

    Args:
        build: ``build(load) -> Model``; with ``all_at_once``, ``build`` must
            accept a (M·S,) tensor of loads (per-scene coefficients) and all
            loads × seeds are solved in one batch.
        loads: the loads, increasing.
        seeds: the seeds (at least 1).
        label: the behaviour counted (one of ``analysis.LABELS``).
        level: the fraction that defines the critical load, in (0, 1].
        callback: called as ``callback(load, fraction, labels)`` after each load.

    Returns:
        :class:`Consistency`.
    """
    from .analysis.classify import LABELS

    loads = check_reals("loads", loads)
    seeds = check_ints("seeds", seeds)
    if not loads:
        raise ValueError("loads must hold at least one load")
    if any(b <= a for a, b in zip(loads[:-1], loads[1:])):
        raise ValueError(f"loads must be strictly increasing, got {loads}")
    if not seeds:
        raise ValueError("seeds must hold at least one seed")
    if label not in LABELS:
        raise ValueError(f"label must be one of {LABELS}, got {label!r}")
    level = check_number("level", level, lambda v: 0 < v <= 1, "a fraction in (0, 1]")
    t0 = time.perf_counter()
    S = len(seeds)
    fractions, labels, conv, lines = [], [], [], []
    if all_at_once:
        lt = torch.tensor(loads, dtype=torch.float64).repeat_interleave(S)
        model = build(lt)
        q0 = model.initial_state(seeds * len(loads), amplitude)
        res = minimize(model, q0, method="batched", gtol=gtol, max_iter=max_iter, time_limit=time_limit,
                       on_nonfinite="return")
        cls = classify(model, res.q, thresholds)
        for i, load in enumerate(loads):
            lab = cls.labels[i * S:(i + 1) * S]
            lines.append(_lines(cls.measures[i * S:(i + 1) * S]))
            labels.append(lab)
            conv.append([bool(c) for c in res.converged[i * S:(i + 1) * S]])
            fractions.append(sum(v == label for v in lab) / S)
            if callback is not None:
                callback(load, fractions[-1], lab)
    else:
        for load in loads:
            model = build(load)
            q0 = model.initial_state(seeds, amplitude)
            res = minimize(model, q0, method="batched", gtol=gtol, max_iter=max_iter, time_limit=time_limit,
                           on_nonfinite="return")
            cls = classify(model, res.q, thresholds)
            lab = cls.labels
            lines.append(_lines(cls.measures))
            labels.append(lab)
            conv.append([bool(c) for c in res.converged])
            fractions.append(sum(v == label for v in lab) / S)
            if callback is not None:
                callback(load, fractions[-1], lab)
    critical = next((p for p, f in zip(loads, fractions) if f >= level), None)
    return Consistency(loads, fractions, labels, conv, critical, float(level), label, seeds,
                       time.perf_counter() - t0, lines)


def _lines(measures: list) -> list:
    return [[len(m["breakthrough_lines"]), m["breakthrough_lines_literal"]] for m in measures]


__all__ = ["Step", "ContinuationResult", "continuation", "Consistency", "seed_consistency"]

