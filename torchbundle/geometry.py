"""Angles -> tangents -> nodes (docs/model.md §1), and the geometry a term sees.

Two layouts of the same numbers:

* component-first, ``(..., 3, F, n)``: each of x, y, z is a contiguous
  (F, n) block. The built-in terms work on these: every loop runs along a
  filament with unit stride, so compiled code vectorises (the node-last
  layout stores 3-vectors with a stride of 3 and does not);
* node-last, ``(..., F, n, 3)`` and ``(..., F, n+1, 3)``: one 3-vector per
  node, the natural layout for custom terms and for reports.
"""
from __future__ import annotations

import torch

from .lattice import Lattice


def tangent_components(q: torch.Tensor) -> torch.Tensor:
    """Unit tangents ``(cos θ cos φ, sin θ cos φ, sin φ)``, component-first (..., 3, F, n)."""
    theta, phi = q[..., 0, :, :], q[..., 1, :, :]
    cphi = torch.cos(phi)
    return torch.stack((torch.cos(theta) * cphi, torch.sin(theta) * cphi, torch.sin(phi)), dim=-3)


def node_components(tc: torch.Tensor, base: torch.Tensor, r: float) -> torch.Tensor:
    """Nodes ``k = 1..n``, ``base[f] + r Σ_{s≤k} t[f,s]``, component-first (..., 3, F, n)."""
    return torch.cumsum(tc, dim=-1) * r + base.t()[..., None]


def tangents(q: torch.Tensor) -> torch.Tensor:
    """Unit tangents ``(cos θ cos φ, sin θ cos φ, sin φ)``, (..., F, n, 3) from q (..., 2, F, n)."""
    return tangent_components(q).movedim(-3, -1)


def positions(t: torch.Tensor, base: torch.Tensor, r: float) -> torch.Tensor:
    """Nodes ``x[f,k] = base[f] + r Σ_{s≤k} t[f,s]``, (..., F, n+1, 3), from tangents (..., F, n, 3)."""
    return _with_base(node_components(t.movedim(-1, -3), base, r).movedim(-3, -1), base)


def _with_base(x_after: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
    """Nodes ``k = 1..n`` (..., F, n, 3) with node 0 = ``base`` (F, 3) put in front: (..., F, n+1, 3)."""
    first = base[:, None, :].to(x_after.dtype).expand(x_after.shape[:-2] + (1, 3))
    return torch.cat((first, x_after), dim=-2)


def half_angle_ratio(theta1, phi1, theta2, phi2):
    """``(1 - p)/(1 + p)`` with ``p = t1·t2``, from the angles, cancellation-free.

    ``1 - p = 2 sin²((φ1-φ2)/2) + 2 cos φ1 cos φ2 sin²((θ1-θ2)/2)`` (the
    haversine form). It equals docs/model.md §3's ``|t1-t2|²/|t1+t2|²``, and, like
    it, keeps full relative precision at small angles, where ``1 - p`` would
    cancel. Near a fold (``p -> -1``) the denominator ``1 + p = 2 - (1 - p)``
    is clamped at a tiny positive value, so the energy is huge but finite and
    the gradient never NaN: a line search backs away from such a trial step.
    """
    one_minus_p = 2 * torch.sin(0.5 * (phi1 - phi2)) ** 2 + 2 * torch.cos(phi1) * torch.cos(phi2) * torch.sin(
        0.5 * (theta1 - theta2)) ** 2
    one_plus_p = torch.clamp_min(2 - one_minus_p, fold_floor(one_minus_p.dtype))
    return one_minus_p / one_plus_p


def fold_floor(dtype: torch.dtype) -> float:
    """The smallest ``|t1 + t2|²``-like denominator a bending ratio divides by
    (see :func:`half_angle_ratio`): sqrt(tiny) in float64, 1e-30 otherwise."""
    return torch.finfo(dtype).tiny ** 0.5 if dtype == torch.float64 else 1e-30


def chord_ratio(tc: torch.Tensor) -> torch.Tensor:
    """docs/model.md §3's ``|t_k - t_{k+1}|² / |t_k + t_{k+1}|²`` per joint,
    (..., F, n-1), from component-first tangents (..., 3, F, n).

    Trig-free, so compiled code reuses the tangents. Its relative error at a
    joint angle α is about ε/α (ε the dtype's epsilon) where the tangents are
    far from +x, 2e-12 at α = 1e-4 in float64: :class:`~torchbundle.Bending`
    uses it in float64 and :func:`half_angle_ratio` (full precision at any α)
    in lower precisions. The denominator is clamped as there.
    """
    a, b = tc[..., :-1], tc[..., 1:]
    dm, dp = a - b, a + b
    return (dm * dm).sum(-3) / torch.clamp_min((dp * dp).sum(-3), fold_floor(tc.dtype))


def safe_norm(v: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``|v|`` with a finite (zero) gradient at ``v = 0`` (the double-where trick)."""
    sq = (v * v).sum(dim)
    nonzero = sq > 0
    return torch.where(nonzero, torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq))), torch.zeros_like(sq))


class Geometry:
    """What an energy term sees of a state.

    Always there:

    * ``q`` (..., 2, F, n): the angles (also ``theta``, ``phi``, (..., F, n));
    * ``lattice``: the lattice (index tensors, ``base``, ``r``, ...);
    * component-first (contiguous per component; what the built-in terms use):
      ``tc`` (..., 3, F, n) tangents, ``tcum`` (..., 3, F, n) their cumulative
      sums, ``xc`` (..., 3, F, n) nodes ``k = 1..n`` (``base + r tcum``) and
      ``xc_before`` (..., 3, F, n) nodes ``k-1`` of the same slices;
    * node-last views of the same numbers: ``t`` (..., F, n, 3),
      ``x_after`` and ``x_before`` (..., F, n, 3), and ``x`` (..., F, n+1, 3)
      with ``x[..., f, 0, :] = base[f]`` (built on first use).

    ``Geometry(q, t, x, lattice)`` takes node-last tangents and nodes as they
    are (any nodes, for tests and custom geometries);
    :meth:`from_angles` builds the component-first arrays from the angles
    and is what :class:`~torchbundle.Model` uses. There ``xc_before`` is
    ``xc - r tc``, a full array rather than a shifted slice of the nodes, so
    no term's backward pays for padding a slice.
    """

    def __init__(self, q: torch.Tensor, t: torch.Tensor, x: torch.Tensor, lattice: Lattice):
        self.q, self.lattice = q, lattice
        self._t, self._x = t, x
        self.tc = t.movedim(-1, -3)
        self.xc = x[..., 1:, :].movedim(-1, -3)
        self.xc_before = x[..., :-1, :].movedim(-1, -3)
        self._tcum = None

    @classmethod
    def from_angles(cls, q: torch.Tensor, lattice: Lattice) -> "Geometry":
        tc = tangent_components(q)
        tcum = torch.cumsum(tc, dim=-1)
        xc = tcum * lattice.r + lattice.base.t()[..., None]  # node_components, with the sum kept
        geom = cls.__new__(cls)
        geom.q, geom.lattice = q, lattice
        geom._t = geom._x = None
        geom.tc, geom.xc, geom._tcum = tc, xc, tcum
        geom.xc_before = xc - lattice.r * tc
        return geom

    @property
    def tcum(self) -> torch.Tensor:
        """``Σ_{s≤k} t_s`` (..., 3, F, n), component-first: the nodes are
        ``base + r tcum``. A term that needs differences of nodes of close
        filaments (the springs) takes them from here without cancellation."""
        if self._tcum is None:
            self._tcum = torch.cumsum(self.tc, dim=-1)
        return self._tcum

    @property
    def t(self) -> torch.Tensor:
        if self._t is None:
            self._t = self.tc.movedim(-3, -1)
        return self._t

    @property
    def x(self) -> torch.Tensor:
        if self._x is None:
            self._x = _with_base(self.x_after, self.lattice.base)
        return self._x

    @property
    def x_after(self) -> torch.Tensor:
        """Nodes ``k = 1..n`` (..., F, n, 3), a view of :attr:`xc`."""
        return self.xc.movedim(-3, -1)

    @property
    def x_before(self) -> torch.Tensor:
        """Nodes ``k-1`` of slices ``k = 1..n`` (..., F, n, 3), a view of :attr:`xc_before`."""
        return self.xc_before.movedim(-3, -1)

    @property
    def theta(self) -> torch.Tensor:
        return self.q[..., 0, :, :]

    @property
    def phi(self) -> torch.Tensor:
        return self.q[..., 1, :, :]

    @property
    def batch_shape(self) -> torch.Size:
        return self.q.shape[:-3]

    def __repr__(self) -> str:
        return (f"Geometry(batch_shape={tuple(self.batch_shape)}, F={self.q.shape[-2]}, n={self.q.shape[-1]}, "
                f"lattice={self.lattice.kind})")


__all__ = ["Geometry", "tangents", "positions", "tangent_components", "node_components", "safe_norm",
           "half_angle_ratio", "chord_ratio", "fold_floor"]
