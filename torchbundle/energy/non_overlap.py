"""The tetrahedral-volume penalty that keeps filaments from crossing (docs/model.md §3, thesis 5.3).

Each cell of the lattice, between node layers ``k-1`` and ``k``, is a
hexahedron (quad cell) or a prism (triangular cell), and the penalty acts on
the volumes of tetrahedra cut from it. The cut is ``cut=``:

* ``"thesis"``: the thesis's four corner tetrahedra at ``a_k, b_{k-1},
  c_{k-1}, d_k`` (one of the cube's two alternating corner sets), and the
  staircase cut of a prism in the order its vertices are listed. Both are
  chiral: a mirror image of a state has another energy;
* ``"achiral"`` (default): the average of the corner tetrahedra of *both*
  alternating sets (all eight corners, weight 1/2), and the average of a
  prism's six staircase cuts (one per vertex order: the three tetrahedra on
  each end triangle weight 1/3, the six middle ones 1/6). The set of
  tetrahedra maps onto itself under every symmetry of the cell, so the term
  is invariant under the lattice's mirrors and rotations and independent of
  vertex order (docs/model-physics.md §3).
"""
from __future__ import annotations

import torch

from ..defaults import C2, CUT, CUTS  # the one list of cuts, the defaults (torchbundle/defaults.py)
from ..geometry import Geometry
from .base import EnergyTerm, per_scene, slice_weight, zero_energy

# Corner tetrahedra of a quad cell's hexahedron between layers k-1 and k, as
# (cell column, layer) for the corner o and the ends of e1, e2, e3; columns
# 0..3 are a, b, c, d and layer 1 is k, 0 is k-1 (docs/model.md §3, T1-T4).
QUAD_TETS = (
    ((0, 1), (0, 0), (1, 1), (2, 1)),  # T1: o = a_k
    ((1, 0), (1, 1), (0, 0), (3, 0)),  # T2: o = b_{k-1}
    ((2, 0), (2, 1), (3, 0), (0, 0)),  # T3: o = c_{k-1}
    ((3, 1), (3, 0), (2, 1), (1, 1)),  # T4: o = d_k
)
# A triangular cell's prism, cut into 3 tetrahedra (P1-P3).
PRISM_TETS = (
    ((0, 0), (1, 0), (2, 0), (0, 1)),  # P1: o = a_{k-1}
    ((1, 0), (2, 0), (0, 1), (1, 1)),  # P2: o = b_{k-1}
    ((2, 0), (0, 1), (1, 1), (2, 1)),  # P3: o = c_{k-1}
)

# The achiral cut of a quad cell: the corner tetrahedron of all eight corners
# (o, its partner in the other layer, its two neighbours in the square a-b-d-c),
# each with weight 1/2. The first four are QUAD_TETS.
_SQUARE_NEIGHBOURS = ((1, 2), (0, 3), (3, 0), (2, 1))  # of a, b, c, d in the square a-b-d-c


def _corner_tet(col: int, layer: int):
    n1, n2 = _SQUARE_NEIGHBOURS[col]
    return ((col, layer), (col, 1 - layer), (n1, layer), (n2, layer))


# the thesis's four corners, then the other alternating set a_{k-1}, b_k, c_k, d_{k-1}
QUAD_TETS_ACHIRAL = QUAD_TETS + tuple(_corner_tet(c, 1 - layer) for c, layer in ((0, 1), (1, 0), (2, 0), (3, 1)))
QUAD_WEIGHTS_ACHIRAL = (0.5,) * 8


def _prism_cuts():
    """The distinct tetrahedra of a prism's six staircase cuts (one per vertex
    order ``(p, q, s)``: ``p q s | p'``, ``q s | p' q'``, ``s | p' q' s'``) and
    each one's weight: how many cuts hold it, over six."""
    from itertools import permutations

    count: dict[frozenset, list] = {}
    for p, q, s in permutations(range(3)):
        for tet in (((p, 0), (q, 0), (s, 0), (p, 1)), ((q, 0), (s, 0), (p, 1), (q, 1)),
                    ((s, 0), (p, 1), (q, 1), (s, 1))):
            key = frozenset(tet)
            count.setdefault(key, [tet, 0])[1] += 1
    tets = tuple(v[0] for v in count.values())
    return tets, tuple(v[1] / 6.0 for v in count.values())


PRISM_TETS_ACHIRAL, PRISM_WEIGHTS_ACHIRAL = _prism_cuts()


def cut_tetrahedra(cell_size: int, cut: str = "thesis") -> tuple[tuple, tuple]:
    """``(tets, weights)`` of a cell's cut: tetrahedra as (column, layer)
    corners ``(o, o+e1, o+e2, o+e3)`` and their weights in the energy."""
    if cut not in CUTS:
        raise ValueError(f"cut must be one of {CUTS}, got {cut!r}")
    if cell_size == 4:
        return (QUAD_TETS, (1.0,) * 4) if cut == "thesis" else (QUAD_TETS_ACHIRAL, QUAD_WEIGHTS_ACHIRAL)
    return (PRISM_TETS, (1.0,) * 3) if cut == "thesis" else (PRISM_TETS_ACHIRAL, PRISM_WEIGHTS_ACHIRAL)


def tetrahedron_layout(cells: torch.Tensor, n: int, cut: str = "thesis") -> torch.Tensor:
    """Flat node indices (T, 4) of (o, o+e1, o+e2, o+e3) for every tetrahedron,
    ordered (cell, slice k = 1..n, corner)."""
    tets, _ = cut_tetrahedra(cells.shape[1], cut)
    N = n + 1
    k = torch.arange(1, n + 1, device=cells.device)  # slice k joins layers k-1 and k
    corners = []
    for tet in tets:
        pts = [cells[:, col:col + 1] * N + (k - 1 + layer) for col, layer in tet]  # each (C, n)
        corners.append(torch.stack(pts, dim=-1))  # (C, n, 4)
    return torch.stack(corners, dim=2).reshape(-1, 4)


def signed_volumes(x_flat: torch.Tensor, layout: torch.Tensor) -> torch.Tensor:
    """``w = e1·(e2×e3)/6`` per tetrahedron, (..., T)."""
    p = x_flat[..., layout, :]  # (..., T, 4, 3)
    e = p[..., 1:, :] - p[..., :1, :]
    return (e[..., 0, :] * torch.linalg.cross(e[..., 1, :], e[..., 2, :])).sum(-1) / 6.0


def corner_volumes(xc_before: torch.Tensor, xc_after: torch.Tensor, cells: torch.Tensor,
                   cut: str = "thesis") -> torch.Tensor:
    """``6w = e1·(e2×e3)`` of every tetrahedron, (..., T_cell, C, n), from the
    component-first nodes ``k-1`` and ``k`` of slices ``k = 1..n`` (each
    (..., 3, F, n), see :attr:`Geometry.xc_before`): six times the values of
    :func:`signed_volumes` over :func:`tetrahedron_layout`, ordered (corner,
    cell, slice) instead of (cell, slice, corner).

    The cells' columns are gathered as whole filaments (rows of n per
    component), so the backward is one row-wise index_add per layer instead
    of a scatter of 3-vectors per node, and every product runs along a
    filament with unit stride.
    """
    tets, _ = cut_tetrahedra(cells.shape[1], cut)
    ncol, C = cells.shape[1], cells.shape[0]
    idx = cells.t().reshape(-1)
    # unbind, not indexing: its backward stacks the gradients instead of
    # zero-filling a whole layer per corner (eager)
    layers = [x.index_select(x.ndim - 2, idx).unflatten(-2, (ncol, C)).unbind(-3) for x in (xc_before, xc_after)]
    ws = []
    for o, p1, p2, p3 in tets:
        xo = layers[o[1]][o[0]]
        e1, e2, e3 = (layers[p[1]][p[0]] - xo for p in (p1, p2, p3))  # each (..., 3, C, n)
        a1, a2, a3 = e1.unbind(-3)
        b1, b2, b3 = e2.unbind(-3)
        c1, c2, c3 = e3.unbind(-3)
        ws.append(a1 * (b2 * c3 - b3 * c2) + a2 * (b3 * c1 - b1 * c3) + a3 * (b1 * c2 - b2 * c1))
    return torch.stack(ws, dim=-3)


def penalty(u: torch.Tensor, c2: torch.Tensor) -> torch.Tensor:
    """``h(u) = exp(-C2 u)`` for ``u ≥ -1``, continued linearly below:
    ``exp(C2)(1 - C2(u + 1))``, so energy and gradient stay finite.

    Each branch sees only its own ``u`` (the double-where trick): where
    ``exp(C2)`` overflows (``C2 > 88`` in float32, ``> 709`` in float64) the
    unused branch would otherwise put ``0 * inf = NaN`` into the gradient of
    every tetrahedron, even at the reference state."""
    low = u < -1
    minus_one = -torch.ones_like(u)
    u_hi = torch.where(low, minus_one, u)
    u_lo = torch.where(low, u, minus_one)
    return torch.where(low, torch.exp(c2) * (1 - c2 * (u_lo + 1)), torch.exp(-c2 * u_hi))


class NonOverlap(EnergyTerm):
    """``E_t = C1 Σ_slices s Σ_tets ω_t h(V/V0)`` over the tetrahedra of every
    cell and slice.

    ``V0 = |w_ref|``. With ``signed`` (default) ``V = w·sign(w_ref)``, negative
    once a tetrahedron inverts; ``signed=False`` uses ``|w|`` as the thesis does.
    ``ω_t``: the weights of the ``cut`` (module docstring; 1 for the thesis's
    cut). ``s``: the slice weight of the model's ``scaling``, the edge length
    ``r`` for ``"per_length"`` (``C1`` is then per unit length of each cell)
    and 1 for ``"thesis"`` (per slice).

    ``c1`` has no default: its calibrated value depends on the form, 0.1 per
    unit length (``torchbundle.defaults.PER_LENGTH``) and 1e-3 per slice
    (``THESIS_PER_NODE``); ``c2`` defaults to 4, the value both chose
    (docs/model.md §7).
    """

    name = "non_overlap"

    def __init__(self, c1, c2=C2, signed: bool = True, cut: str = CUT):
        super().__init__()
        self.coefficient("c1", c1, nonnegative=True, label="c1")
        self.coefficient("c2", c2, nonnegative=True, label="c2")
        if not isinstance(signed, bool):
            raise TypeError(f"signed must be True or False, got {signed!r}")
        self.signed = signed
        if not isinstance(cut, str) or cut not in CUTS:
            raise ValueError(f"cut must be one of {CUTS}, got {cut!r}")
        self.cut = cut

    def is_zero(self) -> bool:
        return bool((self.c1 == 0).all())

    def bind(self, lattice) -> None:
        super().bind(lattice)
        layout = tetrahedron_layout(lattice.cells, lattice.n, self.cut)
        w0 = signed_volumes(lattice.reference_positions().reshape(-1, 3), layout)
        if w0.numel() and bool((w0.abs() <= 1e-14 * lattice.r ** 3).any()):
            raise ValueError("NonOverlap: the lattice has a cell with a degenerate (zero-volume) tetrahedron")
        self.register_buffer("layout", layout)
        self.register_buffer("v0", w0.abs())
        # u = 6w * sign(w0) / (6 v0) in one multiply, laid out (corner, cell, slice) as corner_volumes
        tets, weights = cut_tetrahedra(lattice.cells.shape[1], self.cut)
        T_cell = len(tets)
        per_corner = (torch.sign(w0) / (6.0 * w0.abs())).reshape(lattice.cells.shape[0], lattice.n, T_cell)
        self.register_buffer("scale6", per_corner.permute(2, 0, 1).contiguous())
        # ω_t s per tetrahedron of a cell, (T_cell, 1, 1) against (..., T_cell, C, n)
        w = torch.tensor(weights, dtype=torch.float64) * slice_weight(lattice, self.scaling)
        self.register_buffer("tet_weights", w[:, None, None].contiguous())

    def _reduced(self, geom: Geometry) -> torch.Tensor:
        """``u`` per tetrahedron, (..., T_cell, C, n), ordered as :func:`corner_volumes`."""
        w6 = corner_volumes(geom.xc_before, geom.xc, geom.lattice.cells, self.cut)
        return w6 * self.scale6 if self.signed else w6.abs() * self.scale6.abs()

    def reduced_volumes(self, geom: Geometry) -> torch.Tensor:
        """``u = V / V0`` per tetrahedron, (..., T), ordered (cell, slice, corner) as :func:`tetrahedron_layout`."""
        return self._reduced(geom).movedim(-3, -1).flatten(-3)

    def energy(self, geom: Geometry) -> torch.Tensor:
        if self.layout.shape[0] == 0:
            return zero_energy(geom)
        u = self._reduced(geom)
        return self.c1 * (penalty(u, per_scene(self.c2, 3)) * self.tet_weights).sum((-1, -2, -3))
