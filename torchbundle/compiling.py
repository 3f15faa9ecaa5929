"""``tb.compile_model(model)`` (or ``tb.compile``): the energy path through ``torch.compile`` (inductor).

Eager PyTorch spends most of an evaluation of a bundle's energy and gradient
on the overhead of about a hundred small operators and their backward
(experiments/benchmarks/README.md has the per-term split). Inductor fuses them
into a few C++ loops, for the forward and, through AOTAutograd, for the
backward: the gradient is still autograd's, of the same formulas.

Compiling is slow the first time for each shape (state shape, batch size,
dtype, device); inductor caches the result on disk
(``TORCHINDUCTOR_CACHE_DIR``, by default under /tmp), so a later process with
the same shapes starts much sooner (the times: experiments/benchmarks/README.md,
section 1).

The energy and gradient (what every solver but torch's L-BFGS calls) are
traced once per shape by ``make_fx`` and compiled by inductor directly, with
the model's buffers as graph inputs read at every call, not through dynamo,
whose guards and frame evaluation cost a good part of a compiled evaluation
(experiments/benchmarks/README.md, section 1, "No dynamo at call time"). What dynamo's guards did is kept by the graph's
key (``_GRAPHS``): the model's :func:`structure` (a term replaced, or a
non-tensor setting such as ``NonOverlap.signed`` changed, retraces), the
state's shape, dtype and device, and every buffer's shape. A tensor a term holds outside
its registered buffers cannot be an input; such a model goes through
``torch.compile`` as before, with a warning that names the cause. The
private torch APIs this needs are reached through :mod:`torchbundle._compat`.
"""
from __future__ import annotations

import numpy as np
import torch

from . import _compat
from .model import Model


RECOMPILE_LIMIT = 64  # distinct (shape, dtype, model structure) graphs per process


_DYNAMO = object()  # a graph key whose energy make_fx could not trace: torch.compile serves it
# Traced energy-and-gradient graphs of every model of the process, by key:
# (the model's structure() and the inductor options, the state's shape, dtype
# and device, every buffer's shape). The structure is recomputed when a term
# is replaced or a term's non-tensor setting changes (EnergyTerm counts its
# assignments); buffer shapes change when a batch's coefficients are sliced.
# A new model of a structure and shape seen before (a sweep's, a benchmark's,
# a Model.select copy) reuses the graph.
_GRAPHS: dict = {}


def _setting(v):
    """A module setting as a hashable part of a graph key (a numpy scalar as its Python number)."""
    if isinstance(v, np.generic):
        v = v.item()
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, (tuple, list)) and all(x is None or isinstance(x, (bool, int, float, str)) for x in v):
        return tuple(v)
    return ("object", id(v))  # anything else: this object only


def structure(model: Model) -> tuple:
    """What a traced graph depends on besides its inputs: every module's type,
    its buffers' names in order, and its non-tensor settings (the public
    attributes that are not tensors or modules: ``NonOverlap.signed``, the
    lattice's ``n``, ``r``, ``kind``...)."""
    out = []
    for name, mod in model.named_modules():
        settings = tuple(sorted((k, _setting(v)) for k, v in mod.__dict__.items()
                                if not k.startswith("_") and k not in ("training", "settings_version")
                                and not isinstance(v, (torch.Tensor, torch.nn.Module))))
        out.append((name, type(mod), tuple(k for k, b in mod._buffers.items() if b is not None), settings))
    return tuple(out)


class _CompiledEnergy:
    """The compiled energy of one model.

    ``energy_and_grad`` (every solver but torch's L-BFGS) runs a graph traced
    once per key of ``_GRAPHS`` by ``make_fx`` (``torch.func.grad_and_value``
    of the eager energy, with the model's buffers as inputs) and compiled by
    inductor: no dynamo at call time, so no guards and no frame evaluation
    (what that saves: experiments/benchmarks/README.md, section 1). The buffers are read from the
    model at every call, so coefficients may change value or batch size
    freely; graphs are shared by every model of the same structure (the
    model's copies from ``Model.select`` among them).
    ``__call__`` (the energy alone, differentiated by autograd afterwards:
    torch's L-BFGS) stays a ``torch.compile`` with dynamo's guards.
    """

    def __init__(self, options: dict, direct: bool = True):
        self.options = options
        self.direct = direct
        self.graphs = _GRAPHS  # key -> compiled callable (or _DYNAMO), shared by every model
        self.owner = None
        self.fn = None
        self.gv_owner = None
        self.gv = None
        self.leaves_owner = None  # (model, terms) the next two were found for
        self.leaves = None  # (module, buffer name) of every buffer: the graph's inputs after q
        self.structure = None

    def __call__(self, model: Model, q: torch.Tensor) -> torch.Tensor:
        if self.owner != id(model) or self.fn is None:
            self.fn = torch.compile(model._energy_eager, **self.options)
            self.owner = id(model)
        if type(q) is not torch.Tensor:
            # An nn.Parameter (torch.optim.LBFGS) would fail the graph's type guard
            # and recompile; a view of it is a plain tensor with the same autograd.
            q = q.view_as(q)
        return self.fn(q)

    def energy_and_grad(self, model: Model, q: torch.Tensor):
        """Energy (...) and gradient (..., 2, F, n), forward and backward fused
        in one compiled graph (``torch.func.grad_and_value``; faster than the
        compiled forward plus autograd's backward: experiments/benchmarks/README.md,
        section 1)."""
        if not self.direct:
            return self._dynamo_energy_and_grad(model, q)
        terms = tuple((id(t), t.__dict__.get("settings_version", 0)) for t in model.terms)
        owner = (id(model), terms)
        if self.leaves_owner != owner:  # a new model (a copy) or new terms: find the buffers again
            self.leaves = [(mod, name) for mod in model.modules() for name, b in mod._buffers.items()
                           if b is not None]
            inductor = tuple(sorted((k, _setting(v)) for k, v in (self.options.get("options") or {}).items()))
            self.structure = (structure(model), inductor)
            self.leaves_owner = owner
        bufs = [mod._buffers[name] for mod, name in self.leaves]
        key = (self.structure, q.shape, q.dtype, q.device, tuple(b.shape for b in bufs))
        fn = self.graphs.get(key)
        if fn is None:
            fn = self.graphs[key] = self._trace(model, q, bufs) or _DYNAMO
            if fn is not _DYNAMO:
                _mark(model, q)  # for is_warm in later processes
        if fn is _DYNAMO:
            return self._dynamo_energy_and_grad(model, q)
        g, e = fn(q, *bufs)
        return e, g

    def _trace(self, model: Model, q: torch.Tensor, bufs: list):
        tracer = _compat.inductor_tracer()
        if tracer is None:
            return None
        make_fx, inductor_compile, GuardOnDataDependentSymNode = tracer
        leaves = list(self.leaves)

        def energy_sum(qq, *bb):
            saved = [mod._buffers[name] for mod, name in leaves]
            for (mod, name), b in zip(leaves, bb):
                mod._buffers[name] = b
            try:
                e = model._energy_eager(qq)
            finally:
                for (mod, name), b in zip(leaves, saved):
                    mod._buffers[name] = b
            return e.sum(), e

        grad_and_value = torch.func.grad_and_value(energy_sum, has_aux=True)

        def grad_and_energy(qq, *bb):
            g, (_, e) = grad_and_value(qq, *bb)
            return g, e

        # fake tensors: the graph holds no data, and a branch on a value
        # (which dynamo's fullgraph would refuse too) fails here instead of
        # being baked in
        try:
            gm = make_fx(grad_and_energy, tracing_mode="fake")(q, *bufs)
        except Exception as exc:  # noqa: BLE001  anything else: dynamo's tracer, which handles more
            if not isinstance(exc, GuardOnDataDependentSymNode):
                _trace_fallback(model, exc)
                return None
            names = ", ".join(type(t).__name__ for t in model.terms)
            raise RuntimeError(
                f"tb.compile could not trace this model's energy ({names}) as one graph: a term probably "
                f"branches on a tensor's value (if bool(x > 0): ...), which a compiled graph cannot hold. Use "
                f"torch.where in the term, or tb.compile(model, fullgraph=False) to compile it in pieces "
                f"through dynamo. ({type(exc).__name__}: {str(exc).splitlines()[0]})") from exc
        return inductor_compile(gm, [q] + bufs, options=dict(self.options.get("options") or {}))

    def _dynamo_energy_and_grad(self, model: Model, q: torch.Tensor):
        if self.gv_owner != id(model) or self.gv is None:
            def total(qq):
                e = model._energy_eager(qq)
                return e.sum(), e

            self.gv = torch.compile(torch.func.grad_and_value(total, has_aux=True), **self.options)
            self.gv_owner = id(model)
        g, (_, e) = self.gv(q)
        return e, g

    def __deepcopy__(self, memo):
        # the copy reads its own buffers at each call, so the traced graphs serve it too
        return _CompiledEnergy(dict(self.options), self.direct)


def _trace_fallback(model: Model, exc: Exception) -> None:
    """Say why a model's energy goes through dynamo instead of the traced graph."""
    names = ", ".join(type(t).__name__ for t in model.terms)
    first = (str(exc).splitlines() or [""])[0]
    _compat.log.warning("tb.compile: make_fx could not trace the energy of (%s) (%s: %s); this model's energy "
                        "goes through torch.compile (dynamo) instead, with its guards at every call",
                        names, type(exc).__name__, first)


def _mark(model: Model, q: torch.Tensor) -> None:
    """Write :func:`_marker` for ``model`` and states like ``q`` (nothing where no cache folder is writable)."""
    try:
        path = _marker(model, q.shape, q.dtype, q.device)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()
    except OSError:
        pass


def _marker(model: Model, shape, dtype, device):
    """The file that records, in inductor's on-disk cache, that this model's
    structure has been compiled for this state shape (so a new process finds
    inductor's kernels there and compiles in seconds, not tens of seconds);
    None where this torch has no cache folder to offer (:mod:`torchbundle._compat`)."""
    import hashlib

    folder = _compat.inductor_cache_dir()
    if folder is None:
        return None
    st = tuple((name, f"{t.__module__}.{t.__qualname__}", bufs, settings)
               for name, t, bufs, settings in structure(model))
    key = hashlib.sha1(repr((st, tuple(shape), str(dtype), torch.device(device).type,
                             torch.__version__)).encode()).hexdigest()
    return folder / "torchbundle" / key


def in_process(model: Model, shape=None) -> bool:
    """Whether a traced graph of ``model``'s structure for states of ``shape``
    (default: one scene) is already in this process: compiling a copy then
    costs nothing (no trace, no inductor)."""
    shape = tuple(model.state_shape if shape is None else shape)
    st = structure(model)
    return any(isinstance(k, tuple) and len(k) > 1 and k[0][0] == st and tuple(k[1]) == shape for k in _GRAPHS)


def is_warm(model: Model, shape=None) -> bool:
    """Whether compiling ``model`` for states of ``shape`` (default: one scene)
    is cheap now: a graph of its structure and shape is already in this
    process (:func:`in_process`), or an earlier process compiled it into
    inductor's on-disk cache. The second still costs a trace and a cache
    load in the new process (experiments/benchmarks/README.md, section 7, has
    the time for a thesis bundle), the first nothing."""
    if in_process(model, shape):
        return True
    shape = tuple(model.state_shape if shape is None else shape)
    try:
        path = _marker(model, shape, model.dtype, model.device)
    except Exception:  # noqa: BLE001  no cache directory: not warm
        return False
    return path is not None and path.exists()


def compile_model(model: Model, *, dynamic: bool | None = False, fullgraph: bool = True, mode: str | None = None,
                  cpp_wrapper: bool | None = None, **options) -> Model:
    """Make ``model.energy`` (and so ``energy_and_grad`` and every solver) run
    through ``torch.compile``. Returns the same model, changed in place.
    ``tb.compile`` is the same function (its first name).

    Args:
        model: a :class:`~torchbundle.Model`.
        dynamic: passed to ``torch.compile``. ``False`` (default) specialises
            on the state's shape: fastest, one compile per batch size.
        fullgraph: require one graph, no fallback to eager (the energy path
            has no graph breaks).
        mode: ``torch.compile`` mode (``None``, ``"reduce-overhead"``, ...).
        cpp_wrapper: run the compiled graph from inductor's C++ wrapper
            instead of its Python one. ``None`` (default): on for a model on
            the CPU, where it makes an evaluation faster (some 70 buffers
            are allocated per call) and the first, cold compile slower
            (experiments/benchmarks/README.md, section 1, "The C++ wrapper").
        **options: inductor options (``torch.compile``'s ``options=``), for
            the traced graph and the ``torch.compile`` path alike.

    Raises ``torch._dynamo.config.recompile_limit`` to at least
    ``RECOMPILE_LIMIT`` (64) for the process: every compiled model shares one
    dynamo cache entry list (see the code).

    ``Model.energies`` (the per-term split, for reports) stays eager, and so
    do Hessian-vector products (:func:`~torchbundle.scipy_hessp`), since
    compiled graphs do not support double backward. :func:`uncompile` undoes it.
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    if dynamic not in (None, True, False):
        raise TypeError(f"dynamic must be None, True or False, got {dynamic!r}")
    if not isinstance(fullgraph, bool):
        raise TypeError(f"fullgraph must be True or False, got {fullgraph!r}")
    if cpp_wrapper not in (None, True, False):
        raise TypeError(f"cpp_wrapper must be None, True or False, got {cpp_wrapper!r}")
    if cpp_wrapper is None:
        cpp_wrapper = model.device.type == "cpu"
    if cpp_wrapper:
        options = dict(options, cpp_wrapper=True)
    # Every model's energy_and_grad compiles the same function (torch.func's
    # wrapper), so all models share one dynamo cache: a new model of a shape
    # and dtype seen before reuses its graph (no compile), but the default
    # limit of 8 entries made the ninth distinct (shape, dtype) in a process
    # fail. (isolate_recompiles=True avoids the limit but makes every new
    # model compile again from inductor's cache: a sweep's Model.select
    # copies would each pay it.) The limit is raised in dynamo's global config,
    # never lowered: torch.compile's recompile_limit= argument patches the
    # config around every call. Both measured in experiments/benchmarks/README.md,
    # section 1.
    _compat.raise_recompile_limit(RECOMPILE_LIMIT)
    kw = dict(dynamic=dynamic, fullgraph=fullgraph, mode=mode)
    if options:
        kw["options"] = options
    # The traced path specialises on shapes and traces the whole energy: it
    # serves the default settings; other dynamic/fullgraph/mode go through dynamo.
    direct = dynamic is False and fullgraph and mode is None
    model.__dict__["_compiled"] = _CompiledEnergy(kw, direct=direct)
    return model


compile = compile_model  # noqa: A001  the first name, kept: tb.compile(model)


def uncompile(model: Model) -> Model:
    """Back to the eager energy path. Returns the same model."""
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    model.__dict__.pop("_compiled", None)
    return model


def is_compiled(model: Model) -> bool:
    """Whether ``model``'s energy goes through :func:`compile_model` (until :func:`uncompile`)."""
    return isinstance(model, Model) and model.__dict__.get("_compiled") is not None


__all__ = ["compile_model", "uncompile", "is_compiled", "is_warm", "in_process", "structure",
           "RECOMPILE_LIMIT"]
