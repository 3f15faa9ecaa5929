"""Typed schemas of the command line's configuration, in Hydra's ConfigStore.

``conf/config.yaml`` starts its defaults list with ``torchbundle_schema``
(:class:`Config`), so every group option and override is merged into these
dataclasses: ``lattice.n=abc`` or a misspelt key fails at start-up with
Hydra's own message, not deep inside a solve.

The values of a scene (material, lattice sizes, loads) live in the YAML
files under ``conf/``, once; the schema marks the ones every scene must
set as required (``???``) and gives neutral defaults (zero loads, unit
widths) for the rest.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

LATTICE_KINDS = ("cartesian", "axisymmetric", "triangulated", "hexagonal")
BC_KINDS = ("clamped", "pinned", "clamped_pinned")
CLAMPS = ("penalty", "joint")
DTYPES = ("float64", "float32")


@dataclass
class LatticeConfig:
    """The cross-section (docs/model.md §2). ``l`` rows/rings by ``m`` columns/angles,
    ``n`` edges of a filament, ``length`` L. ``width``/``height`` are read by the
    Cartesian lattice, ``radius`` by the axisymmetric one, ``points_file`` (a CSV
    of ``y, z`` rows, optionally a third 0/1 ``stiff`` column) by the triangulated one,
    ``rings`` and ``spacing`` by the hexagonal one (``1 + 3 rings (rings + 1)`` filaments)."""

    kind: str = MISSING
    l: int = MISSING
    m: int = MISSING
    n: int = MISSING
    length: float = MISSING
    width: float = 1.0
    height: float = 1.0
    radius: float = 1.0
    points_file: Optional[str] = None
    rings: int = 2
    spacing: float = 1.0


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
    ``c2`` (``signed`` tetrahedron volumes), end penalty ``c3``."""

    b_int: float = MISSING
    b_ext: float = MISSING
    k: float = MISSING
    c1: float = MISSING
    c2: float = MISSING
    c3: float = MISSING
    k_diag: Optional[float] = None
    signed: bool = True


@dataclass
class BCConfig:
    """Far-end conditions (docs/model.md §4). ``kind``: clamped, pinned or
    clamped_pinned. ``clamp``: ``penalty`` (the thesis's ``Clamped(c3)``) or
    ``joint`` (``ClampedJoint``, O(1/n²) Euler loads). ``twist``: the pinned
    end cross-section's prescribed rotation angle about +x (radians)."""

    kind: str = MISSING
    clamp: str = "penalty"
    twist: float = 0.0


@dataclass
class SolverConfig:
    """:func:`torchbundle.minimize` settings (docs/model.md §5), and how often the
    progress is logged (every ``log_every`` iterations or ``log_seconds``)."""

    method: str = "lbfgs"
    gtol: float = 1e-5
    max_iter: int = 10000
    time_limit: Optional[float] = None
    history_size: int = 10
    coordinates: str = "edges"  # or "joints" (method scipy): see torchbundle.minimize
    amplitude: float = 0.05
    log_every: int = 1000
    log_seconds: float = 5.0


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
    field: str = "curvature"
    hide_stiff_in_end_view: bool = False
    cmap: str = "viridis"
    stiff_opacity: float = 0.3
    tube_radius: Optional[float] = None
    size: List[int] = dataclasses.field(default_factory=lambda: [1800, 760])


@dataclass
class Config:
    """The whole run. ``job``: ``"solve"`` solves the scene; anything else is a
    dotted path to ``fn(cfg, outdir: pathlib.Path) -> dict`` that runs instead
    (an analysis job), with free-form ``params``. ``terms``: extra energy
    terms, each a ``{_target_: pkg.MyTerm, ...}`` node instantiated by Hydra and
    appended to the model. ``resume``: skip a scene whose ``summary.json``
    (a complete run of the same config) is already in its output dir.
    ``outdir``: where outputs go when there is no Hydra run dir (tests)."""

    lattice: LatticeConfig = dataclasses.field(default_factory=LatticeConfig)
    loads: LoadsConfig = dataclasses.field(default_factory=LoadsConfig)
    material: MaterialConfig = dataclasses.field(default_factory=MaterialConfig)
    bc: BCConfig = dataclasses.field(default_factory=BCConfig)
    solver: SolverConfig = dataclasses.field(default_factory=SolverConfig)
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    seed: int = 0
    name: str = "scene"
    dtype: str = "float64"
    job: str = "solve"
    params: Dict[str, Any] = dataclasses.field(default_factory=dict)
    terms: List[Any] = dataclasses.field(default_factory=list)
    threads: int = 1
    resume: bool = True
    outdir: Optional[str] = None


SCHEMA_NAME = "torchbundle_schema"


def scene_dirname(overrides: str, limit: int = 120) -> str:
    """A sweep job's folder name from Hydra's ``override_dirname``: ``/`` made
    ``_`` (no nested folders), and a long name cut and ended by a hash of the
    whole, so it stays unique, stable between reruns (resume) and within the
    file system's 255-byte limit. Used as ``${tb_dirname:...}`` in conf/config.yaml."""
    import hashlib

    name = str(overrides).replace("/", "_") or "default"
    if len(name) > limit:
        name = name[: limit - 17] + "~" + hashlib.sha256(name.encode()).hexdigest()[:16]
    return name


def register() -> ConfigStore:
    """Store :class:`Config` as ``torchbundle_schema`` and the ``tb_dirname``
    resolver (idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("tb_dirname"):
        OmegaConf.register_new_resolver("tb_dirname", scene_dirname)
    cs = ConfigStore.instance()
    cs.store(name=SCHEMA_NAME, node=Config)
    return cs


register()
