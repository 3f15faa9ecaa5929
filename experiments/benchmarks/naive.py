"""The naive baseline: a straightforward eager implementation of docs/model.md.

One torch op per formula, node gathers by flat index tensors, no fusion, no
shared intermediates: the way one writes the model first. It is the
reference the library's evaluation speed is measured against
(experiments/benchmarks/README.md) and is checked against the library's
energies to 1e-12 before any timing.

Terms: bending, springs (straight k = 0..n and diagonal), non-overlap (signed),
axial, radial pinch, rotation, clamped, pinned (twist 0).
"""
from __future__ import annotations

import torch

import torchbundle as tb


class NaiveBundle:
    """Energy of an axisymmetric (or any) lattice with the given coefficients."""

    def __init__(self, lattice: tb.Lattice, *, b_int, b_ext, k, c1, c2, c3, nx, np_, nrot, dtype=torch.float64):
        lat = lattice.to(dtype)
        self.lat, self.dtype = lat, dtype
        self.n, self.r, F = lat.n, lat.r, lat.num_filaments
        self.coef = dict(b_int=b_int, b_ext=b_ext, k=k, c1=c1, c2=c2, c3=c3, nx=nx, np=np_, nrot=nrot)
        N = self.n + 1
        a, b = lat.pairs[:, 0:1], lat.pairs[:, 1:2]
        kk = torch.arange(N)
        # every straight spring k = 0..n and both diagonals, as flat node indices
        ends = [torch.stack((a * N + kk, b * N + kk), -1).reshape(-1, 2),
                torch.stack((a * N + kk[:-1], b * N + kk[1:]), -1).reshape(-1, 2),
                torch.stack((a * N + kk[1:], b * N + kk[:-1]), -1).reshape(-1, 2)]
        self.spring_i = torch.cat([e[:, 0] for e in ends])
        self.spring_j = torch.cat([e[:, 1] for e in ends])
        from torchbundle.energy.non_overlap import tetrahedron_layout

        self.tets = tetrahedron_layout(lat.cells, self.n)
        x0 = lat.reference_positions().reshape(-1, 3)
        self.d0 = torch.linalg.vector_norm(x0[self.spring_j] - x0[self.spring_i], dim=-1)
        w0 = self._volumes(x0)
        self.v0, self.sign0 = w0.abs(), torch.sign(w0)
        self.bnd = torch.nonzero(lat.boundary).flatten()
        self.rho0 = torch.linalg.vector_norm(lat.base[self.bnd, 1:] - lat.axis, dim=-1)
        self.B = torch.where(lat.stiff, torch.tensor(b_ext, dtype=dtype), torch.tensor(b_int, dtype=dtype))

    def _volumes(self, xf):
        p = xf[self.tets]  # (T, 4, 3)
        e1 = p[:, 1] - p[:, 0]
        e2 = p[:, 2] - p[:, 0]
        e3 = p[:, 3] - p[:, 0]
        return (e1 * torch.linalg.cross(e2, e3, dim=-1)).sum(-1) / 6.0

    def energies(self, q: torch.Tensor) -> dict:
        """Per-term energies of one state q (2, F, n)."""
        c, lat, r = self.coef, self.lat, self.r
        th, ph = q[0], q[1]
        t = torch.stack((torch.cos(th) * torch.cos(ph), torch.sin(th) * torch.cos(ph), torch.sin(ph)), dim=-1)
        x = torch.cat((torch.zeros_like(t[:, :1]), r * torch.cumsum(t, dim=1)), dim=1) + lat.base[:, None, :]
        xf = x.reshape(-1, 3)
        out = {}
        dm = t[:, :-1] - t[:, 1:]
        dp = t[:, :-1] + t[:, 1:]
        ratio = (dm * dm).sum(-1) / (dp * dp).sum(-1)
        out["bending"] = (2.0 * self.B / r * ratio.sum(-1)).sum()
        d = torch.linalg.vector_norm(xf[self.spring_j] - xf[self.spring_i], dim=-1)
        out["springs"] = (0.5 * c["k"] * ((d - self.d0) / self.d0) ** 2).sum()
        u = self._volumes(xf) * self.sign0 / self.v0
        c2 = c["c2"]
        h = torch.where(u >= -1, torch.exp(-c2 * torch.clamp(u, min=-1.0)),
                        torch.exp(torch.tensor(c2, dtype=q.dtype)) * (1 - c2 * (u + 1)))
        out["non_overlap"] = (c["c1"] * h).sum()
        out["axial"] = c["nx"] * x[:, -1, 0].sum()
        rho = torch.linalg.vector_norm(x[self.bnd, 1:, 1:] - lat.axis, dim=-1)
        out["radial_pinch"] = c["np"] * (rho - self.rho0[:, None]).sum()
        disp = x[:, 1:] - lat.base[:, None, :]
        out["rotation"] = -c["nrot"] * (disp * lat.tangent[:, None, :]).sum()
        out["clamped"] = c["c3"] * (q[:, :, 0] ** 2 + q[:, :, -1] ** 2).sum()
        out["pinned"] = c["c3"] * ((x[:, -1, 1:] - lat.base[:, 1:]) ** 2).sum()
        return out

    def energy(self, q):
        return sum(self.energies(q).values())

    def energy_and_grad(self, q):
        qq = q.detach().requires_grad_(True)
        e = self.energy(qq)
        e.backward()
        return e.detach(), qq.grad
