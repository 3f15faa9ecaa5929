"""The one source of torchbundle's defaults: the material presets, the choice
lists and the solver tolerance.

Everything else reads these: the energy terms' and boundary conditions'
signatures, :func:`torchbundle.minimize`, and the command line's schema
(``torchbundle/app/config.py``, whose choice enums are built from the tuples
here). The YAML files under ``torchbundle/conf`` write the same values out
for the reader, and ``tests/test_defaults.py`` checks that every one of them
equals its source here or in a signature.

The rule for a coefficient's Python default (docs/model.md §7): a value the
two calibrations share (``B_int``, ``B_ext``, ``C2``, ``C3``) is the default
of its argument; a value they do not share (``k``, ``C1``: per unit length
in one, per node in the other, 2x and 100x apart) has none, so it must be
given (``tb.Springs(PER_LENGTH.k, PER_LENGTH.k_diag)``). Choices default to
the default material's (``per_length``: ``scaling="per_length"``,
``cut="achiral"``, the ``joint`` clamp).

This module imports nothing from the package: it sits below every layer.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Optional

#: The gradient RMS at which a solve is converged (``tb.minimize(gtol=...)``, ``solver.gtol``).
GTOL = 1e-5

#: The resolution at which a per-node load (the thesis's, ``${tb_per_node:v}`` in the configs)
#: is read in the per-length form: ``v * THESIS_N / L`` per unit length (``material.thesis_n``).
THESIS_N = 12

# -- choice lists (the command line's enums are built from these) -----------------------
#: The coefficients' form (``Model(scaling=...)``, ``material.scaling``).
SCALINGS = ("per_length", "thesis")
#: The non-overlap cut of a cell into tetrahedra (``NonOverlap(cut=...)``, ``material.cut``).
CUTS = ("achiral", "thesis")
#: How a clamped end is modelled (``torchbundle.boundary.clamp(kind=...)``, ``bc.clamp``).
CLAMPS = ("penalty", "joint")
#: The point fields a render colours by (``render_figure(field=...)``, ``render.field``).
RENDER_FIELDS = ("curvature", "displacement", "radial_displacement", "x")
#: The floating dtypes the library is tested in (``Model(dtype=...)``, ``dtype``).
DTYPES = ("float64", "float32")
#: The lattice kinds a calibration gives a length for (``material.lattice_length``).
CALIBRATED_LATTICES = ("axisymmetric", "cartesian")


@dataclass(frozen=True)
class Material:
    """A calibration: everything it chose (docs/calibration.md).

    ``b_int``, ``b_ext``: bending of the interior and stiff filaments;
    ``k``, ``k_diag`` (``None``: ``k``): springs; ``c1``, ``c2``,
    ``signed``, ``cut``: non-overlap; ``c3``: the end penalties;
    ``scaling``: the coefficients' form; ``clamp``: how a clamped end is
    modelled; ``lattice_length``: the bundle length it was calibrated at,
    by lattice kind (the command line's ``lattice.length`` follows it);
    ``thesis_n``: the resolution its per-node loads are read at."""

    name: str
    b_int: float
    b_ext: float
    k: float
    k_diag: Optional[float]
    c1: float
    c2: float
    c3: float
    scaling: str
    cut: str
    clamp: str
    lattice_length: Mapping[str, float]
    signed: bool = True
    thesis_n: int = THESIS_N
    #: the keys of the command line's ``material`` group that are coefficients
    COEFFICIENTS = ("b_int", "b_ext", "k", "k_diag", "c1", "c2", "c3")

    def __post_init__(self):
        object.__setattr__(self, "lattice_length", MappingProxyType(dict(self.lattice_length)))
        for key, choices in (("scaling", SCALINGS), ("cut", CUTS), ("clamp", CLAMPS)):
            if getattr(self, key) not in choices:
                raise ValueError(f"{key} must be one of {choices}, got {getattr(self, key)!r}")
        if set(self.lattice_length) != set(CALIBRATED_LATTICES):
            raise ValueError(f"lattice_length must give {CALIBRATED_LATTICES}, got {sorted(self.lattice_length)}")


#: The recalibrated material (docs/calibration.md, "Recalibrated"; ``material=per_length``, the
#: default): per unit length of filament, the achiral cut, the joint clamp.
PER_LENGTH = Material(
    name="per_length", b_int=0.01, b_ext=0.1, k=0.15, k_diag=0.03, c1=0.1, c2=4.0, c3=100.0,
    scaling="per_length", cut="achiral", clamp="joint",
    lattice_length={"axisymmetric": 1.15, "cartesian": 1.9})

#: The 2026 per-node calibration (docs/calibration.md; ``material=thesis_per_node``): the thesis's
#: per-node sums and chiral cut, its penalty clamp, K = 0.07 and C1 = 1e-3 per node, calibrated at
#: L = 1.4 (axisymmetric) and 2.5 (Cartesian).
THESIS_PER_NODE = Material(
    name="thesis_per_node", b_int=0.01, b_ext=0.1, k=0.07, k_diag=None, c1=1e-3, c2=4.0, c3=100.0,
    scaling="thesis", cut="thesis", clamp="penalty",
    lattice_length={"axisymmetric": 1.4, "cartesian": 2.5})

#: The presets by name (the command line's ``material`` options).
MATERIALS: Mapping[str, Material] = MappingProxyType({m.name: m for m in (PER_LENGTH, THESIS_PER_NODE)})
#: The default material.
MATERIAL = PER_LENGTH

# -- the signatures' defaults: the values every preset shares ------------------------------
B_INT = PER_LENGTH.b_int
B_EXT = PER_LENGTH.b_ext
C2 = PER_LENGTH.c2
C3 = PER_LENGTH.c3
SCALING = PER_LENGTH.scaling
CUT = PER_LENGTH.cut
CLAMP = PER_LENGTH.clamp

#: Sheath containment (docs/containment.md; not part of a calibration): the stiffness and margin
#: that kept every interior node of scene 8.1 at N_p = 1.0 inside its sheath (the term catalogue's).
CONTAINMENT_C = 100.0
CONTAINMENT_MARGIN = 0.05


__all__ = ["GTOL", "THESIS_N", "SCALINGS", "CUTS", "CLAMPS", "RENDER_FIELDS", "DTYPES", "CALIBRATED_LATTICES",
           "Material", "PER_LENGTH", "THESIS_PER_NODE", "MATERIALS", "MATERIAL", "B_INT", "B_EXT", "C2", "C3",
           "SCALING", "CUT", "CLAMP", "CONTAINMENT_C", "CONTAINMENT_MARGIN"]
