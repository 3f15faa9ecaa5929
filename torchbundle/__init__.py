"""torchbundle: static shapes of elastic filament bundles under load.

A PyTorch implementation of the discrete-rod bundle model of the thesis
*Deformation of Filament Bundles*, as written down in ``docs/model.md``. Build a :class:`Model` from a lattice,
energy terms and boundary conditions, then :func:`minimize` it.

The public API is ``__all__``, listed with its docstrings in docs/api.md
(``python docs/make_api.py`` writes it). Names kept for earlier code:
``tb.compile`` (``tb.compile_model``; left out of ``__all__``, so that
``from torchbundle import *`` does not hide the builtin ``compile``), and
``tb.fit(...)`` and ``tb.continuation(...)``, which call the function of that
name in the module ``tb.fit`` / ``tb.continuation``.
"""
from . import defaults  # tb.defaults: the material presets, choice lists and tolerances
from .boundary import BoundaryCondition, Clamped, ClampedJoint, Pinned
from .energy import (AxialLoad, Bending, Containment, EnergyTerm, NonOverlap, PinchLoad, RadialPinchLoad,
                     RotationLoad, Springs)
from .geometry import Geometry, positions, tangents
from .lattice import AxisymmetricLattice, CartesianLattice, HexagonalLattice, Lattice, TriangulatedLattice
from .model import Model
from .compiling import compile_model, is_compiled, uncompile
from .compiling import compile  # noqa: A001  the first name of compile_model, kept (not in __all__)
from .solvers import IterationInfo, NonFiniteError, Result, grad_rms, minimize, scipy_hessp, scipy_objective
from . import analysis, stability, twist
from . import implicit
from .implicit import NotAMinimumError, implicit_equilibrium
from . import continuation, fit
from .fit import FitResult, Observation
from .continuation import seed_consistency
from . import io, render
from .io import ResultFileError, load_result
from . import compiling, energy, geometry, solvers, testing
from . import _modules
from ._version import __version__

energy.testing = testing  # tb.energy.testing too: set here, as testing is a layer above energy
_modules.make_callable(fit, "fit")  # tb.fit(...) is tb.fit.fit(...); import torchbundle.fit gives the module
_modules.make_callable(continuation, "continuation")

__all__ = [
    # lattices, terms, end conditions, the model
    "Lattice", "CartesianLattice", "AxisymmetricLattice", "TriangulatedLattice", "HexagonalLattice",
    "EnergyTerm", "Bending", "Springs", "NonOverlap", "AxialLoad", "PinchLoad", "RadialPinchLoad", "RotationLoad",
    "Containment",
    "BoundaryCondition", "Pinned", "Clamped", "ClampedJoint",
    "Model", "Geometry", "tangents", "positions",
    # solving
    "compile_model", "uncompile", "is_compiled",
    "minimize", "Result", "IterationInfo", "NonFiniteError", "grad_rms", "scipy_objective", "scipy_hessp",
    # studies of solved models
    "implicit_equilibrium", "NotAMinimumError", "FitResult", "Observation", "seed_consistency",
    # results on disk
    "load_result", "ResultFileError",
    # the modules with public names of their own (tb.<module>.<name>)
    "analysis", "compiling", "continuation", "defaults", "energy", "fit", "geometry", "implicit", "io", "render",
    "solvers",
    "stability", "testing", "twist",
    "__version__",
]
