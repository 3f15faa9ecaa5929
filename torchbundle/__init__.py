"""torchbundle: static shapes of elastic filament bundles under load.

A PyTorch implementation of the discrete-rod bundle model of the thesis
*Deformation of Filament Bundles*, as written down in ``docs/model.md``. Build a :class:`Model` from a lattice,
energy terms and boundary conditions, then :func:`minimize` it.
"""
from . import defaults  # tb.defaults: the material presets, choice lists and tolerances
from .boundary import BoundaryCondition, Clamped, ClampedJoint, Pinned
from .energy import (AxialLoad, Bending, Containment, EnergyTerm, NonOverlap, PinchLoad, RadialPinchLoad,
                     RotationLoad, Springs)
from .geometry import Geometry, positions, tangents
from .lattice import AxisymmetricLattice, CartesianLattice, HexagonalLattice, Lattice, TriangulatedLattice
from .model import Model
from .compiling import compile, is_compiled, uncompile  # noqa: A001  tb.compile(model): the energy path through torch.compile
from .solvers import IterationInfo, NonFiniteError, Result, grad_rms, minimize, scipy_hessp, scipy_objective
from . import analysis, stability  # noqa: E402  tb.analysis.classify, tb.stability.critical_load
from . import implicit  # noqa: E402  tb.implicit.attach: differentiable equilibria
from .implicit import NotAMinimumError, implicit_equilibrium  # noqa: E402
from .fit import FitResult, Observation, fit  # noqa: E402  tb.fit (the module: torchbundle.fit in sys.modules)
from .continuation import continuation, seed_consistency  # noqa: E402  load paths
from .io import ResultFileError, load_result

from . import testing  # noqa: E402  tb.testing: checks for (custom) energy terms

from ._version import __version__

__all__ = [
    "Lattice", "CartesianLattice", "AxisymmetricLattice", "TriangulatedLattice", "HexagonalLattice",
    "EnergyTerm", "Bending", "Springs", "NonOverlap", "AxialLoad", "PinchLoad", "RadialPinchLoad", "RotationLoad",
    "Containment",
    "BoundaryCondition", "Pinned", "Clamped", "ClampedJoint",
    "Model", "Geometry", "tangents", "positions", "compile", "uncompile", "is_compiled",
    "minimize", "Result", "IterationInfo", "NonFiniteError", "grad_rms", "scipy_objective", "scipy_hessp",
    "defaults", "testing", "load_result", "ResultFileError", "analysis", "stability", "implicit",
    "implicit_equilibrium", "NotAMinimumError", "fit", "FitResult", "Observation", "continuation",
    "seed_consistency", "__version__",
]
