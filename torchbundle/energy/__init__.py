"""Energy terms, one file per family. Each is an :class:`EnergyTerm`."""
from .base import EnergyTerm
from .bending import Bending
from .containment import Containment
from .loads import AxialLoad, PinchLoad, RadialPinchLoad, RotationLoad
from .non_overlap import NonOverlap
from .springs import Springs

__all__ = ["EnergyTerm", "Bending", "Springs", "NonOverlap", "AxialLoad", "PinchLoad", "RadialPinchLoad",
           "RotationLoad", "Containment"]
