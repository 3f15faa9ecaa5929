"""Argument checks shared by lattices, terms and solvers.

Every public constructor validates its input here, so that bad input fails
with a ``ValueError``/``TypeError`` that names the argument, instead of an
IndexError or a NaN deep inside an energy.
"""
from __future__ import annotations

import math
import numbers

import numpy as np
import torch


def check_int(name: str, value, minimum: int, hint: str = "") -> int:
    if not is_integer(value):
        raise TypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    value = int(value)
    if value < minimum:
        extra = f" {hint}" if hint else ""
        raise ValueError(f"{name} must be >= {minimum}, got {value}.{extra}")
    return value


def is_integer(value) -> bool:
    """A Python or numpy integer (np.int64(5) included), not a bool (np.bool_ included)."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Integral)


def is_real(value) -> bool:
    """A Python or numpy real number (np.float32(1e-5) included), not a bool."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, numbers.Real)


def check_real(name: str, value, what: str = "a real number") -> float:
    """A finite real number (Python or numpy, not a bool), as a float:
    ``TypeError`` for anything else, ``ValueError`` for NaN or inf."""
    if not is_real(value):
        raise TypeError(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def check_number(name: str, value, ok, what: str, integer: bool = False):
    """A Python or numpy number (not a bool) for which ``ok(value)`` holds, as
    a float (an int with ``integer``). ``TypeError`` for anything that is not
    a number, ``ValueError`` where ``ok`` fails; both say ``{name} must be
    {what}, got ...``."""
    if not (is_integer(value) if integer else is_real(value)):
        raise TypeError(f"{name} must be {what}, got {value!r} ({type(value).__name__})")
    value = int(value) if integer else float(value)
    if not ok(value):
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return value


def check_reals(name: str, values) -> list[float]:
    """A sequence of finite real numbers as floats, each named ``name[i]``."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise TypeError(f"{name} must be a sequence of numbers, got {values!r}")
    if isinstance(values, (torch.Tensor, np.ndarray)):
        values = values.tolist()
    return [check_real(f"{name}[{i}]", v) for i, v in enumerate(values)]


def check_ints(name: str, values) -> list[int]:
    """A sequence of integers (Python or numpy, not bools), each named ``name[i]``."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
        raise TypeError(f"{name} must be a sequence of integers, got {values!r}")
    if isinstance(values, (torch.Tensor, np.ndarray)):
        values = values.tolist()
    out = []
    for i, v in enumerate(values):
        if not is_integer(v):
            raise TypeError(f"{name}[{i}] must be an integer, got {v!r} ({type(v).__name__})")
        out.append(int(v))
    return out


def check_nonnegative(name: str, value) -> float:
    """A finite real number >= 0 (Python or numpy), as a float."""
    if not is_real(value):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    return value


def check_positive(name: str, value) -> float:
    if isinstance(value, torch.Tensor) and value.requires_grad:
        raise TypeError(f"{name} is a number of the lattice's geometry and is not differentiable: got a tensor "
                        f"that requires grad ({value!r}); pass float({name}), and differentiate with respect "
                        f"to the energy terms' coefficients instead (tb.implicit)")
    if not is_real(value):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value}")
    return value


def as_coefficient(name: str, value, nonnegative: bool) -> torch.Tensor:
    """A term coefficient as a float64 tensor of batch shape ``()`` or ``(S,)``.

    ``nonnegative`` is for stiffnesses and penalties; loads may have any sign.

    A tensor with ``requires_grad=True`` keeps its autograd connection: the
    result is the tensor itself (an integer tensor cannot require grad), so energies built from it differentiate back to the caller's
    tensor (``tb.implicit``). Any other tensor is copied (detached), so a
    later in-place change of the caller's tensor cannot change the term.
    The checks read the detached values either way.
    """
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a number or a tensor, got {value!r}")
    if isinstance(value, torch.Tensor):
        t = value if value.requires_grad else value.detach().clone()
        if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
            raise TypeError(f"{name} must be a real tensor, got dtype {t.dtype}")
        t = t.to(torch.float64) if not t.is_floating_point() else t
    elif isinstance(value, numbers.Real):
        t = torch.tensor(float(value), dtype=torch.float64)
    else:
        if isinstance(value, np.ndarray) and value.dtype.kind not in "iuf":
            raise TypeError(f"{name} must be a real number or array, got an array of dtype {value.dtype}")
        try:
            t = torch.as_tensor(value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError):
            raise TypeError(f"{name} must be a number or a tensor, got {value!r}") from None
    if t.ndim > 1:
        raise ValueError(f"{name} must be a scalar or a 1-D tensor of one value per scene, got shape {tuple(t.shape)}")
    v = t.detach()
    if not bool(torch.isfinite(v).all()):
        raise ValueError(f"{name} must be finite, got {value!r}: a NaN or inf coefficient makes every energy "
                         f"NaN; check the value in the config or the computation that produced it")
    if nonnegative and bool((v < 0).any()):
        raise ValueError(f"{name} must be >= 0 (a stiffness or penalty), got {value!r}")
    return t
