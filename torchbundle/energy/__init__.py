"""Energy terms, one file per family. Each is an :class:`EnergyTerm`."""
from .base import EnergyTerm
from .bending import Bending
from .containment import Containment
from .loads import AxialLoad, PinchLoad, RadialPinchLoad, RotationLoad
from .non_overlap import NonOverlap
from .springs import Springs

__all__ = ["EnergyTerm", "Bending", "Springs", "NonOverlap", "AxialLoad", "PinchLoad", "RadialPinchLoad",
           "RotationLoad", "Containment"]


def __getattr__(name):
    # tb.energy.testing is tb.testing (the checks for energy terms), loaded on
    # first use: testing imports Model, which imports this package.
    if name == "testing":
        from .. import testing

        return testing
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
