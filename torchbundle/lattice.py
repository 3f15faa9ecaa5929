"""Lattices: where the filaments start and which of them interact (docs/model.md §2).

A lattice is an ``nn.Module`` whose buffers hold the cross-section data that
every energy term works from:

* ``base`` (F, 3): node 0 of each filament, ``(0, y, z)``;
* ``stiff`` (F,) bool: filaments with the outer-sheath bending stiffness;
* ``pairs`` (P, 2): neighbours joined by springs;
* ``cells`` (C, 4) quads ``(a, b, c, d)`` or (C, 3) triangles, for the
  non-overlap penalty;
* ``boundary`` (F,) bool: the outer boundary (radial pinch, rotation);
* ``face_y``, ``face_z`` (F,): +1/-1 on the right/left and top/bottom faces
  of a Cartesian lattice (pinch load), 0 elsewhere;
* ``tangent`` (F, 3): the counter-clockwise tangential direction of the
  rotation load on boundary filaments, 0 elsewhere;
* ``axis`` (2,): the (y, z) of the bundle axis.

Terms never look at the lattice's type, only at these tensors, so a new
lattice needs no new energy code. ``kind`` says which loads make sense
(``PinchLoad`` needs faces, ``RadialPinchLoad`` a round boundary).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ._checks import check_int, check_positive


class Lattice(nn.Module):
    """Base class. Subclasses call :meth:`_set` with numpy arrays."""

    kind: str = "generic"

    def __init__(self, n: int, length: float):
        super().__init__()
        self.n = check_int("n", n, 2, "A filament needs at least 2 edges (n >= 2) to bend.")
        self.length = check_positive("length", length)

    @property
    def r(self) -> float:
        """Edge length ``L / n``."""
        return self.length / self.n

    @property
    def num_filaments(self) -> int:
        return int(self.base.shape[0])

    @property
    def cell_size(self) -> int:
        """4 for quad cells, 3 for triangles."""
        return int(self.cells.shape[1])

    def _set(self, *, base, stiff, pairs, cells, cell_size, boundary, face_y=None, face_z=None, axis=None,
             ij=None):
        base = np.asarray(base, dtype=np.float64).reshape(-1, 3)
        F = base.shape[0]
        yz = base[:, 1:]
        if F > 1:
            d = np.linalg.norm(yz[:, None, :] - yz[None, :, :], axis=-1) + np.eye(F)
            if d.min() <= 1e-12:
                raise ValueError("points: two filaments share the same (y, z) position")
        axis = yz.mean(axis=0) if axis is None else np.asarray(axis, dtype=np.float64)
        boundary = np.asarray(boundary, dtype=bool).reshape(F)
        rel = yz - axis
        alpha = np.arctan2(rel[:, 1], rel[:, 0])
        tangent = np.zeros((F, 3))
        tangent[:, 1] = -np.sin(alpha)
        tangent[:, 2] = np.cos(alpha)
        tangent[~boundary] = 0.0
        self._set_tensors(base, stiff, pairs, cells, cell_size, boundary, face_y, face_z, axis, tangent, ij)

    def _set_tensors(self, base, stiff, pairs, cells, cell_size, boundary, face_y, face_z, axis, tangent, ij):
        F = base.shape[0]
        f64 = torch.float64
        self.register_buffer("base", torch.as_tensor(base, dtype=f64))
        self.register_buffer("stiff", torch.as_tensor(np.asarray(stiff, dtype=bool).reshape(F)))
        self.register_buffer("pairs", torch.as_tensor(np.asarray(pairs, dtype=np.int64).reshape(-1, 2)))
        self.register_buffer("cells", torch.as_tensor(np.asarray(cells, dtype=np.int64).reshape(-1, cell_size)))
        self.register_buffer("boundary", torch.as_tensor(np.asarray(boundary, dtype=bool).reshape(F)))
        fy = np.zeros(F) if face_y is None else np.asarray(face_y, dtype=np.float64)
        fz = np.zeros(F) if face_z is None else np.asarray(face_z, dtype=np.float64)
        self.register_buffer("face_y", torch.as_tensor(fy, dtype=f64))
        self.register_buffer("face_z", torch.as_tensor(fz, dtype=f64))
        self.register_buffer("axis", torch.as_tensor(np.asarray(axis), dtype=f64))
        self.register_buffer("tangent", torch.as_tensor(tangent, dtype=f64))
        ij = np.full((F, 2), -1) if ij is None else np.asarray(ij, dtype=np.int64)
        # (i-1, j-1) row/ring and column/angle index of each filament; -1 where
        # the lattice has no such structure (triangulated).
        self.register_buffer("ij", torch.as_tensor(ij, dtype=torch.int64))

    def reference_positions(self) -> torch.Tensor:
        """Nodes of the straight reference state ``q = 0``, shape (F, n+1, 3)."""
        k = torch.arange(self.n + 1, dtype=self.base.dtype, device=self.base.device)
        x = self.base[:, None, :].repeat(1, self.n + 1, 1)
        x[..., 0] = x[..., 0] + self.r * k
        return x

    def extra_repr(self) -> str:
        F = self.num_filaments if hasattr(self, "base") else "?"
        return f"kind={self.kind}, F={F}, n={self.n}, length={self.length}"


class CartesianLattice(Lattice):
    """``l`` rows (z) by ``m`` columns (y) of filaments, docs/model.md §2.

    Filament ``f = (i-1)*m + (j-1)``; base ``(0, (j-1) W/(m-1), (i-1) H/(l-1))``.
    ``l = m = 1`` is a single filament.
    """

    kind = "cartesian"

    def __init__(self, l: int, m: int, n: int, length: float, width: float = 1.0, height: float = 1.0):
        super().__init__(n, length)
        self.l = check_int("l", l, 1)
        self.m = check_int("m", m, 1)
        self.width = check_positive("width", width)
        self.height = check_positive("height", height)
        l, m = self.l, self.m
        i, j = np.meshgrid(np.arange(l), np.arange(m), indexing="ij")
        i, j = i.ravel(), j.ravel()
        idx = lambda ii, jj: ii * m + jj  # noqa: E731
        y = j * (width / (m - 1)) if m > 1 else np.zeros_like(j, dtype=float)
        z = i * (height / (l - 1)) if l > 1 else np.zeros_like(i, dtype=float)
        base = np.stack([np.zeros(l * m), y, z], axis=1)
        stiff = (i == 0) | (i == l - 1) | (j == 0) | (j == m - 1)
        pairs = [(idx(a, b), idx(a, b + 1)) for a in range(l) for b in range(m - 1)]
        pairs += [(idx(a, b), idx(a + 1, b)) for a in range(l - 1) for b in range(m)]
        cells = [(idx(a, b), idx(a, b + 1), idx(a + 1, b), idx(a + 1, b + 1))
                 for a in range(l - 1) for b in range(m - 1)]
        # Faces exist only in a direction with more than one filament.
        face_y = np.where(j == m - 1, 1.0, 0.0) - np.where(j == 0, 1.0, 0.0) if m > 1 else np.zeros(l * m)
        face_z = np.where(i == l - 1, 1.0, 0.0) - np.where(i == 0, 1.0, 0.0) if l > 1 else np.zeros(l * m)
        axis = base[:, 1:].mean(axis=0)
        # docs/model.md §3 rotation: -e_y on top, +e_y on bottom, -e_z on left, +e_z on right.
        tangent = np.zeros((l * m, 3))
        tangent[:, 1] = -face_z
        tangent[:, 2] = face_y
        self._set_tensors(base, stiff, pairs, cells, 4, stiff, face_y, face_z, axis, tangent,
                          np.stack([i, j], axis=1))

    def extra_repr(self) -> str:
        return f"l={self.l}, m={self.m}, " + super().extra_repr()


class AxisymmetricLattice(Lattice):
    """``l`` concentric rings of ``m`` filaments, docs/model.md §2.

    ``R_i = i Rad / l``, ``α_j = 2π (j-1)/m``; ring ``l`` is the stiff sheath.
    """

    kind = "axisymmetric"

    def __init__(self, l: int, m: int, n: int, length: float, radius: float = 1.0):
        super().__init__(n, length)
        self.l = check_int("l", l, 1)
        self.m = check_int("m", m, 3, "An axisymmetric ring needs at least 3 filaments (m >= 3).")
        self.radius = check_positive("radius", radius)
        l, m = self.l, self.m
        i, j = np.meshgrid(np.arange(l), np.arange(m), indexing="ij")
        i, j = i.ravel(), j.ravel()
        R = (i + 1) * radius / l
        alpha = 2 * math.pi * j / m
        base = np.stack([np.zeros(l * m), R * np.cos(alpha), R * np.sin(alpha)], axis=1)
        idx = lambda ii, jj: ii * m + (jj % m)  # noqa: E731
        pairs = [(idx(a, b), idx(a, b + 1)) for a in range(l) for b in range(m)]
        pairs += [(idx(a, b), idx(a + 1, b)) for a in range(l - 1) for b in range(m)]
        cells = [(idx(a, b), idx(a, b + 1), idx(a + 1, b), idx(a + 1, b + 1))
                 for a in range(l - 1) for b in range(m)]
        stiff = i == l - 1
        tangent = np.zeros((l * m, 3))
        tangent[:, 1] = -np.sin(alpha)
        tangent[:, 2] = np.cos(alpha)
        tangent[~stiff] = 0.0
        self._set_tensors(base, stiff, pairs, cells, 4, stiff, None, None, np.zeros(2), tangent,
                          np.stack([i, j], axis=1))

    def extra_repr(self) -> str:
        return f"l={self.l}, m={self.m}, " + super().extra_repr()


class TriangulatedLattice(Lattice):
    """Any cross-section: filaments at ``points`` (F, 2) = (y, z), docs/model.md §2.

    Pairs are the Delaunay edges, cells its triangles (counter-clockwise).
    ``stiff`` defaults to the convex-hull vertices, which are also the boundary.
    """

    kind = "triangulated"

    def __init__(self, points, n: int, length: float, stiff=None):
        super().__init__(n, length)
        from scipy.spatial import Delaunay, QhullError

        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"points must have shape (F, 2) of (y, z), got {pts.shape}")
        if pts.shape[0] < 3:
            raise ValueError(f"points: a triangulated lattice needs at least 3 filaments, got {pts.shape[0]}")
        if not np.isfinite(pts).all():
            raise ValueError("points must be finite")
        if len(np.unique(pts, axis=0)) < len(pts):
            raise ValueError("points: two filaments share the same (y, z) position")
        _check_not_collinear(pts)
        try:
            tri = Delaunay(pts)
        except QhullError as exc:  # Qhull's own text is some 40 lines of advice: its first line only
            raise ValueError(f"points cannot be triangulated (collinear or degenerate): "
                             f"{str(exc).strip().splitlines()[0]}") from None
        if len(tri.coplanar):
            raise ValueError("points: some points are duplicates or lie on no triangle")
        simp = tri.simplices.copy()
        p = pts[simp]
        cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
        simp[cross < 0] = simp[cross < 0][:, [0, 2, 1]]
        edges = {tuple(sorted((int(s[a]), int(s[b])))) for s in simp for a, b in ((0, 1), (1, 2), (2, 0))}
        pairs = np.array(sorted(edges), dtype=np.int64)
        hull = np.zeros(len(pts), dtype=bool)
        hull[np.unique(tri.convex_hull)] = True
        if stiff is None:
            stiff_mask = hull
        else:
            stiff_mask = np.asarray(stiff, dtype=bool)
            if stiff_mask.shape != (len(pts),):
                raise ValueError(f"stiff must be a boolean mask of shape ({len(pts)},), got {stiff_mask.shape}")
        _check_spacing(pts, pairs)
        base = np.concatenate([np.zeros((len(pts), 1)), pts], axis=1)
        self.points = pts
        self._set(base=base, stiff=stiff_mask, pairs=pairs, cells=simp, cell_size=3, boundary=hull)


#: Neighbours closer than this fraction of the median neighbour spacing are refused: their
#: springs and non-overlap are so stiff against the rest that a solve does not converge
#: (two points 1e-9 apart ran 10,000 iterations, issue 23 item 14).
MIN_SPACING = 1e-3


def _check_not_collinear(pts: np.ndarray) -> None:
    """A cross-section must span two dimensions (Qhull's error says so in 40 lines)."""
    centred = pts - pts.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if not sv[1] > 1e-9 * sv[0]:
        raise ValueError(f"points cannot be triangulated (collinear or degenerate): all {len(pts)} filaments "
                         f"lie on one line, and a triangulated lattice needs a two-dimensional cross-section")


def _check_spacing(pts: np.ndarray, pairs: np.ndarray) -> None:
    """No two neighbours much closer than the typical spacing (:data:`MIN_SPACING`)."""
    d = np.linalg.norm(pts[pairs[:, 0]] - pts[pairs[:, 1]], axis=1)
    median, i = float(np.median(d)), int(np.argmin(d))
    if d[i] < MIN_SPACING * median:
        a, b = (int(v) for v in pairs[i])
        raise ValueError(f"points: filaments {a} and {b} (counting from 0), at (y, z) = ({pts[a, 0]:.6g}, {pts[a, 1]:.6g}) "
                         f"and ({pts[b, 0]:.6g}, {pts[b, 1]:.6g}), are {d[i]:.3g} apart, less than {MIN_SPACING:g} of the "
                         f"median neighbour spacing {median:.3g}; merge or move them")


class HexagonalLattice(TriangulatedLattice):
    """A hexagonal patch: a centre filament and ``rings`` rings around it,
    ``1 + 3 rings (rings + 1)`` filaments at uniform density (thesis 7.4)."""

    def __init__(self, rings: int, n: int, length: float, spacing: float = 1.0):
        rings = check_int("rings", rings, 1)
        spacing = check_positive("spacing", spacing)
        self.rings, self.spacing = rings, spacing
        super().__init__(hexagonal_points(rings, spacing), n, length)


def hexagonal_points(rings: int, spacing: float = 1.0) -> np.ndarray:
    """(y, z) of a hexagonal patch, centre first, then ring by ring."""
    pts = [(0.0, 0.0)]
    dirs = [(math.cos(math.pi / 3 * a), math.sin(math.pi / 3 * a)) for a in range(6)]
    for ring in range(1, rings + 1):
        y, z = ring * dirs[4][0], ring * dirs[4][1]
        for side in range(6):
            for _ in range(ring):
                pts.append((y * spacing, z * spacing))
                y += dirs[side][0]
                z += dirs[side][1]
    return np.array(pts)
