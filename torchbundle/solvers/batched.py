"""A batched L-BFGS: S independent scenes solved together, one evaluation of
the model per step for all the scenes still running.

Each scene has its own L-BFGS history, step length (Armijo backtracking with
quadratic interpolation) and convergence test; a converged or stalled scene
stops moving while the others go on. The scenes are never coupled: this is
not a minimisation of the summed energy with one shared line search.

Two things keep the cost per step proportional to the work left:

* Only the scenes still searching are evaluated: a trial step (and each
  backtrack) evaluates the model on the sub-batch of pending scenes, with the
  per-scene (S,) coefficients sliced to match (:func:`scenes`). A compiled
  model (:func:`torchbundle.compile`) is evaluated in fixed chunks of a few
  scenes instead, and the scenes left over one at a time
  (:func:`chunk_plan`), since every new sub-batch size would be a new
  compile: two graphs serve every step, and a backtrack of one scene costs
  one scene, not the whole batch.
* The curvature pairs of all scenes share one ring position, so the two-loop
  recursion reads each stored pair as a view instead of gathering a copy per
  scene; a scene that stores nothing in a step gets an empty pair
  (``rho = 0``), which the recursion passes through unchanged.

The solver is written as jax-md writes its minimisers: a state
(:class:`BatchedLBFGSState`), an ``init_fn`` that makes the first one from
``q0`` and an ``apply_fn`` that advances every running scene by one
iteration (:func:`lbfgs_fns`); :func:`batched_lbfgs` is the loop around them.
"""
from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Callable

import torch

from .._checks import check_number
from ..defaults import GTOL
from .lbfgs import BATCHED_FIRST_STEP, CURVATURE_RTOL, STALL_ITERATIONS
from .result import IterationInfo, NonFiniteError, Result

STATUS = {0: "running", 1: "converged", 2: "stalled (no decrease; gradient RMS above gtol)", 3: "reached max_iter",
          4: "non-finite at the initial state", 5: "reached time_limit",
          6: "stopped: trial steps beyond the best state gave a non-finite energy or gradient (best finite state kept)",
          7: "interrupted (KeyboardInterrupt)"}


@contextmanager
def scenes(model, index: torch.Tensor, batch: int):
    """Within the block, ``model`` is the sub-batch ``index`` of a batch of
    ``batch`` scenes: every per-scene coefficient (shape (batch,)) is replaced
    by its entries ``index``. Restored on exit, even on error."""
    saved = []
    try:
        for t in model.terms:
            for c in t.coefficient_names:
                v = getattr(t, c)
                if v.ndim == 1 and v.shape[0] == batch:
                    saved.append((t, c, v))
                    setattr(t, c, v.index_select(0, index))
        yield model
    finally:
        for t, c, v in reversed(saved):
            setattr(t, c, v)


def _sliceable(model) -> bool:
    """True when every term keeps its per-scene data in registered coefficients
    (the library's own terms do), so :func:`scenes` can slice the model. A
    custom term might hold per-scene values elsewhere: such a model is always
    evaluated on the whole batch."""
    from .. import boundary, energy

    builtin = {getattr(mod, name) for mod in (energy, boundary) for name in getattr(mod, "__all__", dir(mod))
               if isinstance(getattr(mod, name, None), type)}
    return all(type(t) in builtin for t in model.terms)


def chunk_plan(P: int, chunk: int) -> list[tuple[int, int]]:
    """How :func:`batched_lbfgs` evaluates ``P`` pending scenes on a compiled
    model: ``(start, size)`` blocks of ``chunk`` scenes, then the ``r = P mod
    chunk`` left over one by one, or as one more chunk padded by repeating its
    last scene (``size = chunk``, reaching past ``P``) when ``r > 3 chunk / 4``.

    A compiled evaluation costs about the same per scene at any batch size
    (experiments/benchmarks/README.md, section 3), so a
    padded chunk wastes its padding: with chunks of 8 a sweep's last running
    scene paid for eight. Two graphs serve every step (``chunk`` and 1)."""
    full = P - P % chunk
    plan = [(j, chunk) for j in range(0, full, chunk)]
    r = P - full
    if 4 * r > 3 * chunk:
        plan.append((full, chunk))
    else:
        plan.extend((j, 1) for j in range(full, P))
    return plan


def _two_loop(g, Sh, Yh, rho, ptr: int, gamma):
    """L-BFGS direction ``-H g`` per scene, (S, N), from ring buffers Sh, Yh
    (m, S, N) and rho (m, S) whose newest pair is at slot ``ptr - 1``; empty
    pairs have ``rho = 0``. ``gamma`` (S,) scales the initial inverse Hessian."""
    m = Sh.shape[0]
    qv = g.clone()
    alphas = []
    for j in range(m):
        slot = (ptr - 1 - j) % m
        a = rho[slot] * (Sh[slot] * qv).sum(1)
        qv.addcmul_(a[:, None], Yh[slot], value=-1.0)
        alphas.append(a)
    r = qv.mul_(gamma[:, None])
    for j in reversed(range(m)):
        slot = (ptr - 1 - j) % m
        b = rho[slot] * (Yh[slot] * r).sum(1)
        r.addcmul_((alphas[j] - b)[:, None], Sh[slot])
    return r.neg_()


@dataclass
class BatchedLBFGSState:
    """Everything the batched L-BFGS carries from one iteration to the next.

    ``x``, ``g`` (S, N); ``f`` (S,); ``status`` (S,) codes of :data:`STATUS`;
    the curvature pairs ``Sh``, ``Yh`` (m, S, N) and ``rho`` (m, S) in a ring
    whose next slot is ``ptr``; ``cnt`` pairs stored since a reset, ``gamma``
    the initial inverse-Hessian scale; ``iters`` accepted steps, ``flat``
    steps without real decrease, ``blocked`` non-finite trials since the last
    decrease (all (S,)); ``evals`` model evaluations so far; ``it`` iterations;
    ``moved`` the scenes that stepped in the last one."""

    x: torch.Tensor
    f: torch.Tensor
    g: torch.Tensor
    status: torch.Tensor
    Sh: torch.Tensor
    Yh: torch.Tensor
    rho: torch.Tensor
    ptr: int
    cnt: torch.Tensor
    gamma: torch.Tensor
    iters: torch.Tensor
    flat: torch.Tensor
    blocked: torch.Tensor
    evals: int
    it: int = 0
    moved: torch.Tensor | None = None  # (S,) the scenes that took a step in the last iteration


def lbfgs_fns(fg_all: Callable, fg: Callable, *, gtol: float, history_size: int = 10, c1: float = 1e-4,
              max_backtracks: int = 40, patience: int = STALL_ITERATIONS, max_iter: int = 10000):
    """``(init_fn, apply_fn)`` of the batched L-BFGS.

    ``fg_all(x) -> (f, g)`` evaluates every scene at ``x`` (S, N);
    ``fg(idx, xt, x_rest) -> (f, g)`` the scenes ``idx`` at ``xt`` (P, N).
    ``init_fn(x0)`` returns the first :class:`BatchedLBFGSState`;
    ``apply_fn(state)`` one iteration of every running scene: a two-loop
    direction, an Armijo backtracking line search per scene (quadratic
    interpolation kept in [0.1, 0.5] of the step), the curvature pair, and
    the convergence, stall and iteration tests.
    """

    def init_fn(x0: torch.Tensor) -> BatchedLBFGSState:
        S, N = x0.shape
        dev, dt = x0.device, x0.dtype
        x = x0.detach().clone()
        f, g = fg_all(x)
        finite = torch.isfinite(f) & torch.isfinite(g).all(1)
        status = torch.zeros(S, dtype=torch.long, device=dev)
        status[~finite] = 4
        rms = torch.sqrt((g * g).mean(1))
        status[finite & (rms <= gtol)] = 1
        Sh = torch.zeros(history_size, S, N, dtype=dt, device=dev)
        zeros = torch.zeros(S, dtype=torch.long, device=dev)
        return BatchedLBFGSState(x=x, f=f, g=g, status=status, Sh=Sh, Yh=torch.zeros_like(Sh),
                                 rho=torch.zeros(history_size, S, dtype=dt, device=dev), ptr=0, cnt=zeros.clone(),
                                 gamma=torch.ones(S, dtype=dt, device=dev), iters=zeros.clone(), flat=zeros.clone(),
                                 blocked=zeros.clone(), evals=1)

    def apply_fn(st: BatchedLBFGSState) -> BatchedLBFGSState:
        x, f, g, status = st.x, st.f, st.g, st.status.clone()
        Sh, Yh, rho, cnt, gamma = st.Sh, st.Yh, st.rho.clone(), st.cnt.clone(), st.gamma
        S = x.shape[0]
        dt, dev = x.dtype, x.device
        evals, ptr = st.evals, st.ptr
        blocked = st.blocked.clone()
        active = status == 0
        tiny = torch.finfo(dt).tiny
        # No curvature pair yet: a steepest-descent step of at most 0.1 rad.
        gamma0 = torch.clamp(BATCHED_FIRST_STEP / g.abs().amax(1).clamp_min(tiny), max=1.0)
        d = _two_loop(g, Sh, Yh, rho, ptr, torch.where(cnt > 0, gamma, gamma0))
        gd = (g * d).sum(1)
        bad = active & ~(gd < 0)
        if bool(bad.any()):  # not a descent direction: restart from steepest descent
            cnt[bad] = 0
            rho[:, bad] = 0
            d[bad] = -gamma0[bad, None] * g[bad]
            gd = (g * d).sum(1)
        alpha = torch.ones(S, dtype=dt, device=dev)
        pending = active.clone()
        x_new, f_new, g_new = x.clone(), f.clone(), g.clone()
        for _ in range(max_backtracks):
            pidx = torch.nonzero(pending).flatten()
            a_p = alpha[pidx]
            xt = x[pidx] + a_p[:, None] * d[pidx]
            ft, gt = fg(pidx, xt, x_new)
            evals += 1
            fin = torch.isfinite(ft) & torch.isfinite(gt).all(1)
            blocked[pidx] += (~fin).long()
            f_p, gd_p = f[pidx], gd[pidx]
            ok = fin & (ft <= f_p + c1 * a_p * gd_p)
            acc = pidx[ok]
            x_new[acc], f_new[acc], g_new[acc] = xt[ok], ft[ok], gt[ok]
            pending[acc] = False
            if bool(ok.all()):
                break
            # Quadratic interpolation of the backtrack, kept in [0.1, 0.5] of the step.
            rej = ~ok
            a_r, ft_r, fin_r, gd_r = a_p[rej], ft[rej], fin[rej], gd_p[rej]
            denom = 2 * (ft_r - f_p[rej] - gd_r * a_r)
            interp = -gd_r * a_r ** 2 / torch.where(denom > 0, denom, torch.ones_like(denom))
            interp = torch.where(fin_r & (denom > 0), interp, 0.1 * a_r)
            alpha[pidx[rej]] = torch.minimum(torch.maximum(interp, 0.1 * a_r), 0.5 * a_r)
        moved = active & ~pending
        failed = active & pending
        # A failed line search resets the memory once; a failed steepest step ends the scene.
        status[failed & (cnt == 0)] = 2
        cnt[failed] = 0
        rho[:, failed] = 0
        s_ = x_new - x
        y = g_new - g
        sy = (s_ * y).sum(1)
        yy = (y * y).sum(1)
        store = moved & (sy > CURVATURE_RTOL * torch.sqrt((s_ * s_).sum(1) * yy))
        if bool(store.any()):
            Sh[ptr] = s_
            Yh[ptr] = y
            rho[ptr] = torch.where(store, 1.0 / torch.where(store, sy, torch.ones_like(sy)), torch.zeros_like(sy))
            ptr = (ptr + 1) % Sh.shape[0]
            cnt = torch.where(store, torch.clamp(cnt + 1, max=Sh.shape[0]), cnt)
            gamma = torch.where(store, sy / torch.where(store, yy, torch.ones_like(yy)), gamma)
        # At the floor of the arithmetic the steps stop lowering the energy:
        # a scene with no real decrease for `patience` steps has stalled.
        progress = f - f_new > 1e-14 * f.abs().clamp_min(1.0)
        flat = torch.where(moved & ~progress, st.flat + 1, torch.zeros_like(st.flat))
        blocked = torch.where(moved & progress, torch.zeros_like(blocked), blocked)
        status[(status == 0) & (flat >= patience)] = 2
        iters = st.iters + moved.long()
        rms = torch.sqrt((g_new * g_new).mean(1))
        status[moved & (rms <= gtol)] = 1
        status[(status == 0) & (iters >= max_iter)] = 3
        return replace(st, x=x_new, f=f_new, g=g_new, status=status, rho=rho, ptr=ptr, cnt=cnt, gamma=gamma,
                       iters=iters, flat=flat, blocked=blocked, evals=evals, it=st.it + 1, moved=moved)

    return init_fn, apply_fn


def batched_lbfgs(model, q0, *, gtol=GTOL, max_iter=10000, time_limit=None, history_size=10, callback=None,
                  on_nonfinite="raise", c1=1e-4, max_backtracks=40, patience=STALL_ITERATIONS, subset=None, chunk=None) -> Result:
    """Minimise each scene of ``q0`` (S, 2, F, n) independently. See :func:`torchbundle.minimize`.

    ``subset``: evaluate only the scenes still searching (default: yes, when
    the model's terms keep their per-scene values in coefficients, as the
    built-in ones do). ``chunk``: evaluate the scenes in batches of exactly
    this many, and those left over one at a time (:func:`chunk_plan`;
    default: 8, or S if fewer, for a compiled model, so that two graphs
    serve every step; none otherwise). Results are the same either way, to rounding.
    """
    from ..compiling import is_compiled

    t0 = time.perf_counter()
    shape = q0.shape
    S = shape[0]
    N = q0[0].numel()
    dev = q0.device
    if subset is None:
        subset = _sliceable(model)
    if chunk is None:
        chunk = min(8, S) if is_compiled(model) and subset else 0
    chunk = check_number("chunk", chunk, lambda v: v >= 0, "a non-negative integer (0: no chunks)", integer=True)
    if chunk and not subset:
        raise ValueError("chunk needs subset evaluation: this model has terms that are not sliceable by scene")
    state = tuple(shape[1:])

    def fg_chunks(idx, xt):
        """Scenes ``idx`` in blocks of exactly ``chunk`` or 1 (:func:`chunk_plan`)."""
        P = idx.shape[0]
        plan = chunk_plan(P, chunk)
        pad = max(j + size for j, size in plan) - P
        if pad:
            idx = torch.cat((idx, idx[-1:].expand(pad)))
            xt = torch.cat((xt, xt[-1:].expand(pad, N)))
        es, gs = [], []
        for j, size in plan:
            with scenes(model, idx[j:j + size], S):
                e, g = model.energy_and_grad(xt[j:j + size].reshape((size,) + state))
            es.append(e.reshape(size))
            gs.append(g.reshape(size, N))
        return torch.cat(es)[:P], torch.cat(gs)[:P]

    def fg_all(xf):
        if chunk:
            return fg_chunks(torch.arange(S, device=dev), xf)
        e, g = model.energy_and_grad(xf.reshape(shape))
        return e.reshape(S), g.reshape(S, N)

    def fg(idx, xt, x_rest):
        """Energy (P,) and gradient (P, N) of scenes ``idx`` at ``xt`` (P, N)."""
        P = idx.shape[0]
        if chunk:
            return fg_chunks(idx, xt)
        if P == S:
            return fg_all(xt)
        if subset:
            with scenes(model, idx, S):
                e, g = model.energy_and_grad(xt.reshape((P,) + state))
            return e.reshape(P), g.reshape(P, N)
        full = x_rest.clone()
        full[idx] = xt
        e, g = fg_all(full)
        return e[idx], g[idx]

    init_fn, apply_fn = lbfgs_fns(fg_all, fg, gtol=gtol, history_size=history_size, c1=c1,
                                  max_backtracks=max_backtracks, patience=patience, max_iter=max_iter)
    st = init_fn(q0.detach().reshape(S, N))
    history = [[v] for v in st.f.tolist()]
    interrupted = None
    try:
        while st.it < max_iter:
            active = st.status == 0
            if not bool(active.any()):
                break
            if time_limit is not None and time.perf_counter() - t0 > time_limit:
                st.status[active] = 5
                break
            st = apply_fn(st)
            f_list = st.f.tolist()
            for sidx in torch.nonzero(st.moved).flatten().tolist():
                history[sidx].append(f_list[sidx])
            if callback is not None:
                rms = torch.sqrt((st.g * st.g).mean(1))
                callback(IterationInfo(st.it, st.f.detach().clone(), rms.detach().clone(), time.perf_counter() - t0,
                                       st.evals))
    except KeyboardInterrupt as exc:
        # Ctrl-C stops the solve (and a sweep around it); the last accepted
        # state of every scene rides along on the exception as exc.result.
        interrupted = exc
        st.status[st.status == 0] = 7
    status = st.status
    status[status == 0] = 3
    status[(status == 2) & (st.blocked > 0)] = 6
    q = st.x.reshape(shape)
    rms = torch.sqrt((st.g * st.g).mean(1))
    with torch.no_grad():
        energies = {k: v.detach().expand(S).clone() for k, v in model.energies(q).items()}
    counts = {STATUS[k]: int((status == k).sum()) for k in STATUS if int((status == k).sum())}
    message = "; ".join(f"{v}/{S} {k}" for k, v in counts.items())
    res = Result(q=q, energy=st.f.detach(), energies=energies, grad_rms=rms.detach(), converged=status == 1,
                 iterations=st.iters, evaluations=st.evals, wall_time=time.perf_counter() - t0, message=message,
                 method="batched", history=history)
    res.reasons = [STATUS[int(v)] for v in status]  # why each scene stopped
    if interrupted is not None:
        interrupted.result = res
        raise interrupted
    if bool((status == 4).any()) and on_nonfinite == "raise":
        raise NonFiniteError(f"{int((status == 4).sum())} scene(s) have a non-finite energy or gradient at the "
                             f"initial state (check the loads and q0)", res)
    if bool((status == 6).any()) and on_nonfinite == "raise":
        raise NonFiniteError(f"{int((status == 6).sum())} scene(s) stopped because trial steps gave a non-finite "
                             f"energy or gradient; the best finite states are kept in .result (check custom terms, "
                             f"the loads, and float32 overflow)", res)
    return res
