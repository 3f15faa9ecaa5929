"""Energy terms, one file per family. Each is an :class:`EnergyTerm`.

``tb.energy.testing`` is :mod:`torchbundle.testing` (the checks for energy
terms): the package's ``__init__`` sets it, since testing builds Models, a
layer above this one.
"""
from .base import EnergyTerm
from .bending import Bending
from .containment import Containment
from .loads import AxialLoad, PinchLoad, RadialPinchLoad, RotationLoad
from .non_overlap import NonOverlap
from .springs import Springs

__all__ = ["EnergyTerm", "Bending", "Springs", "NonOverlap", "AxialLoad", "PinchLoad", "RadialPinchLoad",
           "RotationLoad", "Containment"]

