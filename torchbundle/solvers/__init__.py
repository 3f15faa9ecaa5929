"""Solvers: one module a method, the result types at the bottom.

* :mod:`.result` -- :class:`Result`, :class:`IterationInfo`, :class:`NonFiniteError`, :func:`grad_rms`;
* :mod:`.lbfgs` -- torch.optim.LBFGS; :mod:`.scipy_bridge` -- SciPy L-BFGS-B and the bridge;
* :mod:`.batched` -- the batched L-BFGS (a state and a step function);
* :mod:`.hessian` -- the exact sparse Hessian from batched Hessian-vector products;
* :mod:`.newton` -- damped Newton on that Hessian; :mod:`.certify` -- the stability certificate and saddle escape;
* :mod:`.dispatch` -- :func:`minimize`, the dispatcher, and the ``auto`` rules.
"""
from .result import IterationInfo, NonFiniteError, Result, grad_rms
from .scipy_bridge import scipy_hessp, scipy_objective
from .dispatch import METHODS, minimize

__all__ = ["minimize", "Result", "IterationInfo", "NonFiniteError", "grad_rms", "scipy_objective", "scipy_hessp",
           "METHODS"]
