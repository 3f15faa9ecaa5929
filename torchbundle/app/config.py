"""Typed schemas of the command line's configuration, in Hydra's ConfigStore.

``conf/config.yaml`` starts its defaults list with ``torchbundle_schema``
(:class:`Config`), and each lattice option with its own schema
(``lattice/<kind>_schema``), so every group option and override is merged
into these dataclasses: ``lattice.n=abc``, a misspelt key or a value outside
a fixed set of choices (the :class:`enum.Enum` fields: ``solver.method``,
``solver.coordinates``, ``render.field``, ``dtype``, ``bc.clamp``,
``material.scaling``, ``material.cut``) fails at start-up with
the key and the allowed values, before any folder is made
(:mod:`torchbundle.app.main`). Each enum is built from the library's one
tuple of its values (``torchbundle/defaults.py``, the solvers' method table
and coordinates), and the schema's defaults are the library's
(``torchbundle.defaults``: ``GTOL``, ``THESIS_N``, the default material's
scaling, cut and clamp). Ranges and scene compatibility are checked by
:func:`torchbundle.app.cli.validate`.

The scene is built by Hydra's ``instantiate``: the lattice node, each of
``scene_terms`` and each of ``bc.conditions`` is a ``_target_`` node. The
values of a scene (material, lattice sizes, loads) live once in the YAML
files under ``torchbundle/conf``: the term catalogue
(``conf/term_catalogue/``) interpolates ``material.*`` and ``loads.*``, so
``material.b_int=0.02`` reaches ``Bending``, and ``lattice.length`` of the
axisymmetric and Cartesian lattices interpolates
``material.lattice_length``, so a material brings the lengths it was
calibrated at. ``tests/test_defaults.py`` checks every YAML value and
schema default against its source in the library.
"""
from __future__ import annotations

import dataclasses
import os
import enum
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


from .. import defaults as _defaults
from ..solvers.dispatch import COORDINATES as _COORDINATES
from ..solvers.registry import names as _solver_names


class _Choice(str, enum.Enum):
    """A fixed set of string values; formats as its value (``f"{m}"`` is ``lbfgs``)."""

    def __str__(self) -> str:
        return str(self.value)

    __format__ = str.__format__


def _choices(name: str, values) -> type[_Choice]:
    """The choice enum ``name`` of the library's tuple ``values``, in its order."""
    return _Choice(name, [(v, v) for v in values])


# Every choice list is the library's one tuple: the method table (torchbundle/solvers/registry.py),
# the solvers' coordinates (torchbundle/solvers/dispatch.py) and torchbundle/defaults.py.
SolverMethod = _choices("SolverMethod", _solver_names())
Coordinates = _choices("Coordinates", _COORDINATES)
RenderField = _choices("RenderField", _defaults.RENDER_FIELDS)
Scaling = _choices("Scaling", _defaults.SCALINGS)
Cut = _choices("Cut", _defaults.CUTS)
Clamp = _choices("Clamp", _defaults.CLAMPS)
DType = _choices("DType", _defaults.DTYPES)


def plain(v):
    """The value of a choice (a config's Enum member), else ``v``."""
    return v.value if isinstance(v, enum.Enum) else v


DTYPES = _defaults.DTYPES


@dataclass
class CartesianLatticeConfig:
    """``torchbundle.CartesianLattice``: ``l`` rows (z) by ``m`` columns (y), ``n``
    edges a filament, length ``length``, cross-section ``width`` x ``height``."""

    _target_: str = MISSING
    l: int = MISSING
    m: int = MISSING
    n: int = MISSING
    length: float = MISSING
    width: float = 1.0
    height: float = 1.0


@dataclass
class AxisymmetricLatticeConfig:
    """``torchbundle.AxisymmetricLattice``: ``l`` rings of ``m`` filaments, radius ``radius``."""

    _target_: str = MISSING
    l: int = MISSING
    m: int = MISSING
    n: int = MISSING
    length: float = MISSING
    radius: float = 1.0


@dataclass
class TriangulatedLatticeConfig:
    """``torchbundle.TriangulatedLattice`` of the ``y, z`` (optionally ``stiff``)
    rows of the CSV ``points_file`` (:func:`torchbundle.app.cli.triangulated_lattice`)."""

    _target_: str = MISSING
    points_file: str = MISSING
    n: int = MISSING
    length: float = MISSING


@dataclass
class HexagonalLatticeConfig:
    """``torchbundle.HexagonalLattice``: a centre filament and ``rings`` rings,
    ``1 + 3 rings (rings + 1)`` filaments ``spacing`` apart."""

    _target_: str = MISSING
    rings: int = MISSING
    n: int = MISSING
    length: float = MISSING
    spacing: float = 1.0


LATTICE_SCHEMAS = {"cartesian": CartesianLatticeConfig, "axisymmetric": AxisymmetricLatticeConfig,
                   "triangulated": TriangulatedLatticeConfig, "hexagonal": HexagonalLatticeConfig}
LATTICE_KINDS = tuple(LATTICE_SCHEMAS)


@dataclass
class LoadsConfig:
    """Loads with the thesis's symbols (docs/model.md §3): axial ``nx`` (compressive),
    pinch ``ny``, ``nz`` (Cartesian only), radial pinch ``np`` (axisymmetric and
    triangulated), rotation ``nrot``. A zero load is not assembled."""

    nx: float = 0.0
    ny: float = 0.0
    nz: float = 0.0
    np: float = 0.0
    nrot: float = 0.0


@dataclass
class MaterialConfig:
    """Stiffnesses and penalties (docs/model.md §3–4): bending ``b_int``/``b_ext``,
    springs ``k`` (diagonals ``k_diag``, default ``k``), non-overlap ``c1``,
    ``c2`` (``signed`` tetrahedron volumes), end penalty ``c3``; and the
    bundle lengths the material was calibrated at, ``lattice_length`` by
    lattice kind, which ``lattice.length`` of ``lattice=axisymmetric`` and
    ``cartesian`` follows. The ``material`` group (``conf/material/``:
    ``per_length``, the default, or ``thesis_per_node``) writes out the
    presets of ``torchbundle.defaults.MATERIALS`` (tests/test_defaults.py
    checks that they agree); the term catalogue interpolates them."""

    b_int: float = MISSING
    b_ext: float = MISSING
    k: float = MISSING
    c1: float = MISSING
    c2: float = MISSING
    c3: float = MISSING
    k_diag: Optional[float] = None
    signed: bool = True
    # The form of the coefficients (docs/model.md, "Per-length coefficients")
    # and the non-overlap cut ("Achiral non-overlap cut"): per_length and
    # achiral, in which the defaults were calibrated (docs/calibration.md);
    # thesis/thesis is the thesis's per-node form and chiral cut.
    scaling: Scaling = Scaling[_defaults.MATERIAL.scaling]
    cut: Cut = Cut[_defaults.MATERIAL.cut]
    # The resolution at which a per-node value written ${tb_per_node:v} (the
    # thesis's loads in conf/experiment/thesis/) is read: with
    # scaling=per_length it is v * thesis_n / lattice.length, the same total
    # force on a filament as v on each of thesis_n nodes; with scaling=thesis, v.
    thesis_n: int = _defaults.THESIS_N
    # the bundle lengths it was calibrated at (conf/lattice/{axisymmetric,cartesian}.yaml read them);
    # a material of your own without them gets the default material's
    lattice_length: Dict[str, float] = dataclasses.field(
        default_factory=lambda: dict(_defaults.MATERIAL.lattice_length))


@dataclass
class BCConfig:
    """End conditions (docs/model.md §4, docs/cli.md): ``conditions``, a mapping
    of ``_target_`` nodes (boundary conditions) from the term catalogue. The
    ``bc`` option names what it builds (``kind``, recorded in
    ``summary.json``; not used to build):

    ``clamped_clamped`` (both ends clamped, far end pinned; the thesis's
    column, 4π²B/L²), ``clamped_pinned`` (base clamped, far end pinned,
    ≈ 2.046π²B/L²), ``pinned_pinned`` (far end pinned, π²B/L²),
    ``clamped_free`` (base clamped only, π²B/4L²) and ``rotation`` (both ends
    clamped, far end free to move sideways and turn: the rotation scenes,
    thesis 6.2; π²B/L²).

    ``clamp``: how a clamped end is modelled: ``joint`` (the default,
    ``ClampedJoint``: a fixed tangent beyond the end, Euler loads O(1/n²)) or
    ``penalty`` (the thesis's ``Clamped(c3)``: the end edge held along +x,
    O(1/n), its clamped length ``L - r`` depends on n).
    ``twist``: the pinned end cross-section's prescribed rotation angle
    about +x (radians)."""

    kind: str = MISSING
    clamp: Clamp = Clamp[_defaults.MATERIAL.clamp]
    twist: float = 0.0
    conditions: Dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclass
class SolverConfig:
    """:func:`torchbundle.minimize` settings (docs/model.md §5), and how often the
    progress is logged (every ``log_every`` iterations or ``log_seconds``).
    ``time_limit``: none by default (a run is never cut short by the clock
    unless asked). ``certify``/``escape``: the certificate and the saddle
    escape of :func:`torchbundle.minimize`. ``compile``: run the energy
    through :func:`torchbundle.compile` (then ``auto`` runs its L-BFGS stage
    compiled)."""

    method: SolverMethod = SolverMethod.auto
    gtol: float = _defaults.GTOL
    max_iter: int = 10000
    time_limit: Optional[float] = None
    history_size: int = 10
    coordinates: Coordinates = Coordinates.edges  # joints: method scipy only, see torchbundle.minimize
    amplitude: float = 0.05
    log_every: int = 1000
    log_seconds: float = 5.0
    certify: bool = True  # min_eigenvalue and stable in summary.json (docs/solvers.md)
    # GiB of resident memory the run may reach; null: what it holds plus 90% of the machine's
    # available memory; 0: none. A solve past it stops with status not_converged and says so.
    memory_limit: Optional[float] = None
    escape: bool = True  # a saddle is pushed along its negative mode and solved again
    # tb.compile the model before the solve: the first scene of a structure pays
    # the compile (docs/cli.md has the times, cold and from inductor's disk cache),
    # later scenes of a sweep in the same process reuse the graph (docs/solvers.md, "auto")
    compile: bool = False


@dataclass
class RenderConfig:
    """The figure of a run, ``bundle.png`` (:func:`torchbundle.render.render_figure`):
    side and end view side by side. ``field``: the point field the tubes are
    coloured by (``curvature``, ``displacement``, ``radial_displacement``,
    ``x``). The stiff sheath is a light translucent outline
    (``stiff_opacity``); ``hide_stiff_in_end_view`` leaves it out of the end
    view. ``tube_radius`` None: a tenth of the median neighbour spacing.
    ``size``: the largest [width, height] in pixels (the figure shrinks to
    the bundle's shape)."""

    enabled: bool = True
    field: RenderField = RenderField.curvature
    hide_stiff_in_end_view: bool = False
    cmap: str = "viridis"
    stiff_opacity: float = 0.3
    tube_radius: Optional[float] = None
    size: List[int] = dataclasses.field(default_factory=lambda: [1800, 760])


@dataclass
class Config:
    """The whole run. ``job``: ``"solve"`` solves the scene; anything else is a
    dotted path to ``fn(cfg, outdir: pathlib.Path) -> dict`` that runs instead
    (an analysis job), with free-form ``params``. ``scene_terms``: the
    built-in energy terms, ``_target_`` nodes from the term catalogue (a term
    whose coefficients are all zero is left out). ``terms``: extra energy
    terms, each a ``{_target_: pkg.MyTerm, ...}`` node instantiated by Hydra
    and appended to the model. ``resume``: ``true`` skips a scene whose
    ``summary.json`` (a complete run of the same config) is in its output
    dir and whose status is ``converged``, and re-runs it otherwise; ``all``
    skips any complete run, converged or not; ``false`` re-runs every scene.
    ``outdir``: where outputs go when there is no Hydra run dir (tests; a
    multirun refuses it). ``name``: the scene's name, one path component."""

    lattice: Any = MISSING
    loads: LoadsConfig = dataclasses.field(default_factory=LoadsConfig)
    material: MaterialConfig = dataclasses.field(default_factory=MaterialConfig)
    bc: BCConfig = dataclasses.field(default_factory=BCConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    seed: int = 0
    name: str = "scene"
    dtype: DType = DType.float64
    job: str = "solve"
    params: Dict[str, Any] = dataclasses.field(default_factory=dict)
    scene_terms: Dict[str, Any] = dataclasses.field(default_factory=dict)
    terms: List[Any] = dataclasses.field(default_factory=list)
    threads: int = 1
    resume: Any = True
    outdir: Optional[str] = None


SCHEMA_NAME = "torchbundle_schema"


def scene_dirname(overrides: str, limit: int = 120) -> str:
    """A sweep job's folder name from Hydra's ``override_dirname``: ``/`` made
    ``_`` (no nested folders), and a long name cut and ended by a hash of the
    whole, so it stays unique, stable between reruns (resume) and within the
    file system's 255-byte limit. Used as ``${tb_dirname:...}`` in torchbundle/conf/config.yaml."""
    import hashlib

    name = str(overrides).replace("/", "_") or "default"
    if len(name) > limit:
        name = name[: limit - 17] + "~" + hashlib.sha256(name.encode()).hexdigest()[:16]
    return name


def per_node(value, *, _root_) -> float:
    """``${tb_per_node:v}``: a distributed load ``v`` given per node, as the
    thesis gives its loads, read at ``material.thesis_n`` nodes: with
    ``material.scaling=per_length`` it becomes ``v * thesis_n / lattice.length``
    per unit length (the same total force on a filament), with ``thesis``
    it stays ``v`` per node (docs/model.md, "Per-length coefficients")."""
    from omegaconf import OmegaConf

    v = float(value)
    scaling = str(OmegaConf.select(_root_, "material.scaling", default="per_length"))
    if scaling.endswith("thesis"):  # the Enum member or its name
        return v
    n0 = int(OmegaConf.select(_root_, "material.thesis_n", default=_defaults.THESIS_N))
    length = OmegaConf.select(_root_, "lattice.length")
    if length is None:
        raise ValueError("tb_per_node: a per-node value needs lattice.length to convert it")
    length = float(length)
    if not length > 0:
        raise ValueError(f"tb_per_node: lattice.length must be > 0, got {length}")
    return v * n0 / length


def register() -> ConfigStore:
    """Store :class:`Config` as ``torchbundle_schema`` and the ``tb_dirname``,
    ``tb_per_node`` and ``tb_pid`` resolvers (idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("tb_dirname"):
        OmegaConf.register_new_resolver("tb_dirname", scene_dirname)
    if not OmegaConf.has_resolver("tb_per_node"):
        OmegaConf.register_new_resolver("tb_per_node", per_node)
    if not OmegaConf.has_resolver("tb_pid"):  # in the run folder's name: two runs of one second differ
        OmegaConf.register_new_resolver("tb_pid", os.getpid)
    cs = ConfigStore.instance()
    cs.store(name=SCHEMA_NAME, node=Config)
    for kind, node in LATTICE_SCHEMAS.items():
        cs.store(group="lattice", name=f"{kind}_schema", node=node)
    return cs


register()
