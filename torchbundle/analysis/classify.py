"""What a configuration is doing: one behaviour label per scene (thesis 6.1, 8.1-8.2).

Labels, checked in this order (the first that applies wins). Each rule quotes the
thesis sentence it implements (docs/analysis.md has the same list).

``breakthrough``
    Some spoke of filaments breaks through the boundary, and the breakthrough
    is localised: at most a fraction ``breakthrough_fraction`` of the spokes.
    Thesis 8.2.2: "at least one angular index j, every filament must have a
    mean radial deformed distance greater than its undeformed radial
    distance" (:func:`~torchbundle.analysis.measures.breakthrough`); 6.1.2:
    "characterised by localised external filament buckling". A bundle that
    swells uniformly (the non-overlap penalty ``C1 exp(-C2 u)`` pushes an
    unloaded bundle outward) meets the literal criterion on every spoke.
``rotated``
    The cross-sections turn about the axis: the boundary filaments' mean
    rotation angle is above a threshold and at least the interior's (checked
    right after breakthrough: the sheath is being turned). Thesis 6.2: "This
    was to allow for behaviour whereby one end of the bundle could rotate ...
    rotation is clearly visible."
``pinched`` (a pinch that is not a buckle)
    The boundary moved inward, the interior's deflection is, to a tolerance,
    the affine squeeze of each cross-section that a pinch produces
    (:func:`~torchbundle.analysis.measures.affine_squeeze`: the symmetric
    in-plane strain ``S_k`` of each layer fitted to the interior filaments
    leaves a residual of at most ``affine`` of the deflection's RMS, and
    ``S_k`` squeezes), and no interior filament shortens beyond
    ``shortening``. Such a state is ``pinched`` even where its deflection
    exceeds ``buckle``: thesis 6 (before 6.1): "The understanding of
    pinching is relatively intuitive as the external boundary deforming
    inwards", and 6.1: "we consider buckling to be behaviour which opposes a
    lateral force by reducing the length of the bundle when projected along
    the direction parallel to the applied load". Rings turning by different
    amounts or in opposite senses are not an affine strain (the symmetric map
    has no rotation part), so torsional buckling inside a pinched sheath
    stays ``torsional_buckling``.
``torsional_buckling``
    Interior filaments are buckled (below) and at least half of them buckle
    in the tangential direction. Thesis 8.2.1: "the internal buckling
    criterion was almost exclusively met by configurations which showed
    internal filaments buckling in a direction orthogonal to the radius ...
    henceforth be referred to as torsional buckling". ``alternating`` says
    whether consecutive rings turn in opposite directions ("organised into
    rings of alternating direction", 8.3).
``internal_buckling``
    Interior filaments are buckled, not mainly tangentially. Thesis 6.1.1:
    "characterised by regions of high density bunching while the external
    filaments showed very little deformation".
``rotated`` (again)
    Without buckling, ``|mean twist|`` of the whole section is above the
    ``rotation`` threshold (thesis 6.2, as above).
``pinched``
    The boundary moved inward by at least ``pinch`` (thesis 6, as above:
    "the external boundary deforming inwards"; 8.1).
``straight``
    None of these.

"Buckled" uses the non-affine deflection
(:func:`~torchbundle.analysis.measures.nonaffine_deflection`): a uniform
pinch or a rigid twist of the cross-section is not buckling, filaments
deflecting on their own are; a filament whose end shortening exceeds a
threshold is buckled too (a folded-back, collapsed filament can end with
hardly any lateral deflection). The interior filaments are those off the
lattice's boundary (all of them when every filament is on the boundary,
e.g. a single filament).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import torch

from .._checks import check_number
from ..model import Model
from . import measures as M

LABELS = ("straight", "pinched", "internal_buckling", "breakthrough", "torsional_buckling", "rotated")


@dataclass
class Thresholds:
    """The thresholds of :func:`classify` (all dimensionless).

    Attributes:
        buckle: a filament is buckled when its largest non-affine deflection
            exceeds ``buckle · L`` (default 0.005: 0.12 for L = 24).
        shortening: a filament is also buckled when its end shortening
            exceeds this (default 0.02; a pinch alone shortens by ~1e-3).
        tangential: torsional when at least this fraction of the buckled
            interior filaments has its largest deflection mainly tangential
            (``|d·ê_t| > |d·ê_r|``; default 0.5: the calibrated thesis scene
            of Figure 8.3, alternating rings, has exactly half).
        rotation: rotated when ``|mean_k ψ_k|`` (:func:`~torchbundle.analysis.measures.global_twist`)
            is at least this many radians (default 0.02).
        pinch: pinched when the largest relative inward boundary
            displacement over the layers (:func:`~torchbundle.analysis.measures.pinch_depth`)
            is at least this (default 0.01, i.e. 1% of the radius / half width).
        breakthrough_margin: a spoke breaks through when every filament's mean
            radius exceeds its reference by this many lattice spacings
            (default 0.1; 0 is the thesis's literal ``>``, which the residual
            deformation of a solve to gtol can meet).
        breakthrough_fraction: the largest fraction of the spokes that may
            break through for the label ``breakthrough`` (default 0.5).
        handedness: a ring has a handedness when its mean tangential
            deflection exceeds ``handedness · L`` (default 1e-4).
        affine: a pinch squeezes the interior affinely when the residual of the
            best symmetric strain of each cross-section is at most this
            fraction of the interior deflection's RMS
            (:func:`~torchbundle.analysis.measures.affine_squeeze`; default
            0.5: at most a quarter of its square norm is not a squeeze; an
            exact squeeze gives 0, torsional and internal buckling of the
            thesis scenes 0.88-0.99).
    """

    buckle: float = 0.005
    shortening: float = 0.02
    tangential: float = 0.5
    rotation: float = 0.02
    pinch: float = 0.01
    breakthrough_margin: float = 0.1
    breakthrough_fraction: float = 0.5
    handedness: float = 1e-4
    affine: float = 0.5

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            setattr(self, f.name, check_number(f"thresholds: {f.name}", v, lambda x: math.isfinite(x) and x >= 0,
                                               "a finite number >= 0"))


@dataclass
class Classification:
    """The outcome of :func:`classify`, one entry per scene.

    labels: list of S labels (from ``LABELS``); alternating: list of S bools
    (rings of alternating handedness; meaningful for ``torsional_buckling``);
    measures: list of S dicts of JSON-serialisable numbers behind the labels;
    thresholds: the :class:`Thresholds` used; batched: whether q had a batch dimension.
    """

    labels: list
    alternating: list
    measures: list
    thresholds: Thresholds
    batched: bool = False
    _extra: dict = field(default_factory=dict, repr=False)

    @property
    def label(self) -> str:
        """The label of an unbatched (single-scene) classification."""
        if self.batched:
            raise ValueError("classification of a batch: use .labels (one per scene)")
        return self.labels[0]

    def scene(self, s: int = 0) -> dict:
        """``{"label", "alternating", "measures", "thresholds"}`` of scene s, JSON-serialisable."""
        return {"label": self.labels[s], "alternating": bool(self.alternating[s]), "measures": self.measures[s],
                "thresholds": asdict(self.thresholds)}

    def to_dict(self) -> dict:
        """JSON-serialisable: the scene dict, or ``{"scenes": [...]}`` for a batch."""
        if not self.batched:
            return self.scene(0)
        return {"scenes": [self.scene(s) for s in range(len(self.labels))]}


def _alternating(signs: list[int]) -> bool:
    nz = [s for s in signs if s != 0]
    return len(nz) >= 2 and all(a == -b for a, b in zip(nz[:-1], nz[1:]))


def classify(model: Model, q: torch.Tensor, thresholds: Thresholds | None = None, **overrides) -> Classification:
    """Label the behaviour of state ``q`` and return the measures behind it.

    Args:
        model: the :class:`~torchbundle.Model` (its lattice is used).
        q: (2, F, n) or (S, 2, F, n) solved states.
        thresholds: a :class:`Thresholds`; keyword ``overrides`` replace single
            fields (``classify(model, q, buckle=0.01)``).

    Returns:
        :class:`Classification` (``.label`` for one scene, ``.labels`` for a batch).
    """
    if not isinstance(model, Model):
        raise TypeError(f"model must be a torchbundle Model, got {type(model).__name__}")
    q = model.check_state(q)
    if q.ndim > 4:
        raise ValueError(f"q must be (2, F, n) or (S, 2, F, n), got {tuple(q.shape)}")
    with torch.no_grad():
        x = model.positions(q.detach())
    return classify_positions(model.lattice, x, thresholds, **overrides)


def classify_positions(lattice, x: torch.Tensor, thresholds: Thresholds | None = None,
                       **overrides) -> Classification:
    """:func:`classify` from node positions ``x`` (F, n+1, 3) or (S, F, n+1, 3) of ``lattice``
    (for states built by hand, or read back from a result file)."""
    if thresholds is None:
        thresholds = Thresholds()
    elif not isinstance(thresholds, Thresholds):
        raise TypeError(f"thresholds must be a Thresholds, got {type(thresholds).__name__}")
    if overrides:
        names = {f.name for f in fields(Thresholds)}
        bad = sorted(set(overrides) - names)
        if bad:
            raise TypeError(f"unknown threshold(s) {bad}; Thresholds has {sorted(names)}")
        thresholds = Thresholds(**{**asdict(thresholds), **overrides})
    x = M._check(x, lattice)
    batched = x.ndim == 4
    if x.ndim > 4:
        raise ValueError(f"x must be (F, n+1, 3) or (S, F, n+1, 3), got {tuple(x.shape)}")
    x = x if batched else x[None]
    lat = lattice
    th = thresholds
    L = lat.length
    with torch.no_grad():
        short = M.end_shortening(x, lat)                     # (S, F)
        maxdef = M.max_deflection(x, lat)                    # (S, F)
        na = torch.linalg.vector_norm(M.nonaffine_deflection(x, lat), dim=-1).amax(-1)  # (S, F)
        _, code = M.buckling_direction(x, lat)               # (S, F)
        pinch_mean, pinch_max = M.pinch_depth(x, lat)
        twist_mean, twist_max = M.global_twist(x, lat)
        ang = M.rotation_angles(x, lat).mean(-1)  # (S, F) mean over the layers
        off_axis = M.reference_radius(lat) > 1e-12
        ring_t = M.ring_tangential(x, lat)                   # (S, R)
        hand = torch.where(ring_t.abs() > th.handedness * L, torch.sign(ring_t), torch.zeros_like(ring_t))
        lines = M.breakthrough_lines(x, lat, th.breakthrough_margin)  # (S, J)
        lit = M.breakthrough_lines(x, lat, 0.0)  # the thesis's word-for-word criterion
        rho_bar = M.mean_radius(x, lat)
        rho0 = M.reference_radius(lat)
        squeeze_ratio, squeeze_strain, _ = M.affine_squeeze(x, lat)  # (S,), (S, n+1)
    interior = ~lat.boundary
    if not bool(interior.any()):
        interior = torch.ones_like(lat.boundary)
    outer_ring = int(M.ring_index(lat).max())
    labels, alternating, meas = [], [], []
    for s in range(x.shape[0]):
        buckled = interior & ((na[s] > th.buckle * L) | (short[s] > th.shortening))
        nb = int(buckled.sum())
        tang = (code[s][buckled].abs() == 2).sum().item() / nb if nb else 0.0
        nl = int(lines[s].sum()) if lines.shape[-1] else 0
        bt = 0 < nl <= th.breakthrough_fraction * lines.shape[-1]
        signs = [int(v) for v in hand[s].tolist()]
        alt = _alternating(signs[:outer_ring]) if outer_ring > 0 else False
        ob, oi = lat.boundary & off_axis, interior & off_axis & ~lat.boundary
        tw_b = float(ang[s][ob].mean()) if bool(ob.any()) else 0.0
        tw_i = float(ang[s][oi].mean()) if bool(oi.any()) else 0.0
        # the sheath turning at least as much as the interior: the bundle is being turned
        # (rotation load, thesis 6.2), not buckling torsionally inside a still sheath (8.2.1)
        turned = abs(tw_b) >= th.rotation and abs(tw_b) >= abs(tw_i)
        # a pinch that squeezes the interior affinely and shortens no filament is not a buckle
        squeezed = (float(pinch_max[s]) >= th.pinch and float(squeeze_strain[s][1:].mean()) < 0
                    and float(squeeze_ratio[s]) <= th.affine and not bool((interior & (short[s] > th.shortening)).any()))
        if bt:
            label = "breakthrough"
        elif turned:
            label = "rotated"
        elif nb and squeezed:
            label = "pinched"
        elif nb and tang >= th.tangential:
            label = "torsional_buckling"
        elif nb:
            label = "internal_buckling"
        elif abs(float(twist_mean[s])) >= th.rotation:
            label = "rotated"
        elif float(pinch_max[s]) >= th.pinch:
            label = "pinched"
        else:
            label = "straight"
        labels.append(label)
        alternating.append(bool(alt))
        meas.append({
            "end_shortening_mean": float(short[s].mean()),
            "end_shortening_max": float(short[s].max()),
            # end node behind the base plane: folded back, a collapse rather than a buckle
            "folded_fraction": float((short[s] > 1).to(torch.float64).mean()),
            "max_deflection": float(maxdef[s].max()),
            "max_deflection_interior": float(maxdef[s][interior].max()),
            "max_nonaffine_deflection_interior": float(na[s][interior].max()),
            "buckled_fraction_interior": nb / int(interior.sum()),
            "tangential_fraction": tang,
            "pinch_depth_mean": float(pinch_mean[s]),
            "pinch_depth_max": float(pinch_max[s]),
            "affine_squeeze_residual": float(squeeze_ratio[s]),
            "squeeze_strain_min": float(squeeze_strain[s].min()),
            "twist_mean": float(twist_mean[s]),
            "twist_max": float(twist_max[s]),
            "twist_boundary": tw_b,
            "twist_interior": tw_i,
            "ring_tangential": [float(v) for v in ring_t[s].tolist()],
            "ring_handedness": signs,
            "breakthrough_lines": [int(i) for i in torch.nonzero(lines[s]).flatten().tolist()],
            "breakthrough_lines_literal": int(lit[s].sum()) if lit.shape[-1] else 0,
            "mean_radius_excess_max": float(((rho_bar[s] - rho0) / torch.where(rho0 > 0, rho0, torch.ones_like(rho0)))
                                            [rho0 > 0].max()) if bool((rho0 > 0).any()) else 0.0,
        })
    return Classification(labels, alternating, meas, th, batched)


__all__ = ["LABELS", "Thresholds", "Classification", "classify", "classify_positions"]
