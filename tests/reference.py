"""Naive loop implementations of docs/model.md, written from the spec and
independently of the vectorised code, for comparison on random states."""
from __future__ import annotations

import math

import numpy as np


def nodes(q, base, n, L):
    """x[f, k] by explicit summation."""
    th, ph = q[0], q[1]
    F = th.shape[0]
    r = L / n
    x = np.zeros((F, n + 1, 3))
    for f in range(F):
        x[f, 0] = base[f]
        for k in range(1, n + 1):
            t = np.array([math.cos(th[f, k - 1]) * math.cos(ph[f, k - 1]),
                          math.sin(th[f, k - 1]) * math.cos(ph[f, k - 1]), math.sin(ph[f, k - 1])])
            x[f, k] = x[f, k - 1] + r * t
    return x


def tangent(theta, phi):
    return np.array([math.cos(theta) * math.cos(phi), math.sin(theta) * math.cos(phi), math.sin(phi)])


def bending(q, stiff, n, L, b_int, b_ext):
    r = L / n
    E = 0.0
    for f in range(q.shape[1]):
        B = b_ext if stiff[f] else b_int
        for k in range(n - 1):
            t1, t2 = tangent(q[0, f, k], q[1, f, k]), tangent(q[0, f, k + 1], q[1, f, k + 1])
            p = float(t1 @ t2)
            E += 2 * B / r * (1 - p) / (1 + p)
    return E


def springs(x, x0, pairs, n, K, Kd):
    E = 0.0
    g = lambda d, d0, k: 0.5 * k * ((d - d0) / d0) ** 2  # noqa: E731
    for a, b in pairs:
        for k in range(n + 1):
            E += g(np.linalg.norm(x[b, k] - x[a, k]), np.linalg.norm(x0[b, k] - x0[a, k]), K)
        for k in range(n):
            E += g(np.linalg.norm(x[b, k + 1] - x[a, k]), np.linalg.norm(x0[b, k + 1] - x0[a, k]), Kd)
        for k in range(1, n + 1):
            E += g(np.linalg.norm(x[b, k - 1] - x[a, k]), np.linalg.norm(x0[b, k - 1] - x0[a, k]), Kd)
    return E


def _tets(X, cell, k):
    if len(cell) == 4:
        a, b, c, d = (X[i] for i in cell)
        return [(a[k], a[k - 1], b[k], c[k]), (b[k - 1], b[k], a[k - 1], d[k - 1]),
                (c[k - 1], c[k], d[k - 1], a[k - 1]), (d[k], d[k - 1], c[k], b[k])]
    a, b, c = (X[i] for i in cell)
    return [(a[k - 1], b[k - 1], c[k - 1], a[k]), (b[k - 1], c[k - 1], a[k], b[k]),
            (c[k - 1], a[k], b[k], c[k])]


def _tets_achiral(X, cell, k):
    """Both alternating corner sets of a hexahedron (weight 1/2 each), or a prism's six staircase
    cuts (weight 1/6 each, one per vertex order): [(tet, weight)]."""
    from itertools import permutations

    if len(cell) == 4:
        a, b, c, d = (X[i] for i in cell)
        nb = {0: (1, 2), 1: (0, 3), 2: (3, 0), 3: (2, 1)}
        cols = (a, b, c, d)
        out = []
        for col in range(4):
            for lay in (k, k - 1):
                other = k - 1 if lay == k else k
                out.append(((cols[col][lay], cols[col][other], cols[nb[col][0]][lay], cols[nb[col][1]][lay]), 0.5))
        return out
    out = []
    for p, q, s in permutations([X[i] for i in cell]):
        out += [((p[k - 1], q[k - 1], s[k - 1], p[k]), 1 / 6), ((q[k - 1], s[k - 1], p[k], q[k]), 1 / 6),
                ((s[k - 1], p[k], q[k], s[k]), 1 / 6)]
    return out


def volume(o, p1, p2, p3):
    return float(np.dot(p1 - o, np.cross(p2 - o, p3 - o))) / 6.0


def non_overlap(x, x0, cells, n, c1, c2, signed=True, cut="thesis"):
    E = 0.0
    for cell in cells:
        for k in range(1, n + 1):
            if cut == "thesis":
                pairs = [(t, t0, 1.0) for t, t0 in zip(_tets(x, cell, k), _tets(x0, cell, k))]
            else:
                pairs = [(t, t0, wt) for (t, wt), (t0, _) in zip(_tets_achiral(x, cell, k), _tets_achiral(x0, cell, k))]
            for tet, tet0, weight in pairs:
                w, w0 = volume(*tet), volume(*tet0)
                V = w * np.sign(w0) if signed else abs(w)
                u = V / abs(w0)
                E += weight * c1 * (math.exp(-c2 * u) if u >= -1 else math.exp(c2) * (1 - c2 * (u + 1)))
    return E


def link_springs(q, x, base, pairs, n, r, k_len, k_shear):
    """The per-length coupling, from its definition: stretch and slide of each link at edge midpoints."""
    E = 0.0
    for a, b in pairs:
        d0 = np.linalg.norm(base[b] - base[a])
        for k in range(1, n + 1):
            ta, tb = tangent(q[0, a, k - 1], q[1, a, k - 1]), tangent(q[0, b, k - 1], q[1, b, k - 1])
            ma, mb = 0.5 * (x[a, k - 1] + x[a, k]), 0.5 * (x[b, k - 1] + x[b, k])
            tau = (ta + tb) / 2
            delta = mb - ma
            slide = float(delta @ tau)
            eps = math.sqrt(max(float(delta @ delta) - slide ** 2, 0.0)) / d0 - 1
            E += r * (0.5 * k_len * eps ** 2 + 0.5 * k_shear * (slide / d0) ** 2)
    return E


def axial(x, N):
    return N * sum(x[f, -1, 0] for f in range(x.shape[0]))


def pinch(x, base, lattice_ij, l, m, Ny, Nz):
    E = 0.0
    for f, (i, j) in enumerate(lattice_ij):
        u = x[f, 1:] - base[f]
        if m > 1 and j == m - 1:
            E += Ny * u[:, 1].sum()
        if m > 1 and j == 0:
            E -= Ny * u[:, 1].sum()
        if l > 1 and i == l - 1:
            E += Nz * u[:, 2].sum()
        if l > 1 and i == 0:
            E -= Nz * u[:, 2].sum()
    return E


def radial_pinch(x, base, boundary, axis, Np, w=None):
    E = 0.0
    w = np.ones(x.shape[1] - 1) if w is None else w
    for f in np.nonzero(boundary)[0]:
        rho0 = np.linalg.norm(base[f, 1:] - axis)
        for k in range(1, x.shape[1]):
            E += w[k - 1] * Np * (np.linalg.norm(x[f, k, 1:] - axis) - rho0)
    return E


def rotation_cartesian(x, base, ij, l, m, Nrot):
    E = 0.0
    for f, (i, j) in enumerate(ij):
        e = np.zeros(3)
        if l > 1 and i == l - 1:
            e += [0, -1, 0]
        if l > 1 and i == 0:
            e += [0, 1, 0]
        if m > 1 and j == 0:
            e += [0, 0, -1]
        if m > 1 and j == m - 1:
            e += [0, 0, 1]
        E -= Nrot * sum(e @ (x[f, k] - base[f]) for k in range(1, x.shape[1]))
    return E


def rotation_axisymmetric(x, base, ij, l, m, Nrot, w=None):
    E = 0.0
    w = np.ones(x.shape[1] - 1) if w is None else w
    for f, (i, j) in enumerate(ij):
        if i != l - 1:
            continue
        a = 2 * math.pi * j / m
        e = np.array([0, -math.sin(a), math.cos(a)])
        E -= Nrot * sum(w[k - 1] * (e @ (x[f, k] - base[f])) for k in range(1, x.shape[1]))
    return E


def pinned(x, base, axis, C3, twist=0.0):
    c, s = math.cos(twist), math.sin(twist)
    E = 0.0
    for f in range(x.shape[0]):
        p = base[f, 1:] - axis
        target = np.array([c * p[0] - s * p[1], s * p[0] + c * p[1]])
        E += C3 * float(np.sum((x[f, -1, 1:] - axis - target) ** 2))
    return E


def clamped(q, C3):
    return C3 * float((q[:, :, 0] ** 2).sum() + (q[:, :, -1] ** 2).sum())


def clamped_joint(q, stiff, n, L, b_int, b_ext):
    r = L / n
    ex = np.array([1.0, 0, 0])
    E = 0.0
    for f in range(q.shape[1]):
        B = b_ext if stiff[f] else b_int
        for k in (0, n - 1):
            t = tangent(q[0, f, k], q[1, f, k])
            E += 4 * B / r * np.sum((ex - t) ** 2) / np.sum((ex + t) ** 2)
    return E
