"""A 2D pose graph and its least-squares solution (Gauss-Newton on SE(2), sparse).

Nodes are poses ``(x, y, yaw)``; an edge ``(i, j, z, info)`` says that node ``j`` seen from node
``i`` is at ``z`` (``x_i^-1 x_j``), with the ``3x3`` information matrix ``info`` of that
measurement. The error of an edge is expressed in the frame of ``z`` (Grisetti et al., "A tutorial
on graph-based SLAM", 2010, section IV):

    e = [R_z^T (R_i^T (t_j - t_i) - t_z),  wrap(yaw_j - yaw_i - yaw_z)]

and the solver minimises ``sum rho(e^T info e)`` with node 0 held fixed, where ``rho`` is the
identity for edges marked ``robust=False`` and the Cauchy kernel ``c^2 log(1 + s / c^2)`` for the
others (a wrong loop closure then pulls with a bounded force instead of a quadratic one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pfslam.se2 import wrap_angle


@dataclass
class Edges:
    """``E`` edges: node indices ``i``, ``j`` (E,), measurements ``z`` (E, 3), information
    ``info`` (E, 3, 3), and ``robust`` (E,) bool: whether the Cauchy kernel applies."""

    i: np.ndarray
    j: np.ndarray
    z: np.ndarray
    info: np.ndarray
    robust: np.ndarray

    def __len__(self) -> int:
        return int(self.i.shape[0])

    def subset(self, keep: np.ndarray) -> "Edges":
        return Edges(self.i[keep], self.j[keep], self.z[keep], self.info[keep], self.robust[keep])

    @staticmethod
    def concat(parts: list["Edges"]) -> "Edges":
        return Edges(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                       ("i", "j", "z", "info", "robust")))


def edge_errors(poses: np.ndarray, edges: Edges) -> np.ndarray:
    """``(E, 3)`` errors of ``edges`` at ``poses`` (see the module docstring)."""
    pi, pj, z = poses[edges.i], poses[edges.j], edges.z
    ci, si = np.cos(pi[:, 2]), np.sin(pi[:, 2])
    dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
    lx, ly = ci * dx + si * dy - z[:, 0], -si * dx + ci * dy - z[:, 1]
    cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
    return np.stack([cz * lx + sz * ly, -sz * lx + cz * ly,
                     wrap_angle(pj[:, 2] - pi[:, 2] - z[:, 2])], axis=1)


def chi2(poses: np.ndarray, edges: Edges) -> np.ndarray:
    """``(E,)`` squared Mahalanobis errors ``e^T info e``."""
    e = edge_errors(poses, edges)
    return np.einsum("ea,eab,eb->e", e, edges.info, e)


def _jacobians(poses: np.ndarray, edges: Edges) -> tuple[np.ndarray, np.ndarray]:
    pi, pj, z = poses[edges.i], poses[edges.j], edges.z
    ci, si = np.cos(pi[:, 2]), np.sin(pi[:, 2])
    cz, sz = np.cos(z[:, 2]), np.sin(z[:, 2])
    dx, dy = pj[:, 0] - pi[:, 0], pj[:, 1] - pi[:, 1]
    n = len(edges)
    rzt = np.zeros((n, 2, 2))  # R_z^T
    rzt[:, 0, 0], rzt[:, 0, 1], rzt[:, 1, 0], rzt[:, 1, 1] = cz, sz, -sz, cz
    rit = np.zeros((n, 2, 2))  # R_i^T
    rit[:, 0, 0], rit[:, 0, 1], rit[:, 1, 0], rit[:, 1, 1] = ci, si, -si, ci
    drit = np.stack([-si * dx + ci * dy, -ci * dx - si * dy], axis=1)  # d(R_i^T) / dyaw_i (t_j - t_i)
    m = np.einsum("eab,ebc->eac", rzt, rit)
    a = np.zeros((n, 3, 3))
    b = np.zeros((n, 3, 3))
    a[:, :2, :2] = -m
    a[:, :2, 2] = np.einsum("eab,eb->ea", rzt, drit)
    a[:, 2, 2] = -1.0
    b[:, :2, :2] = m
    b[:, 2, 2] = 1.0
    return a, b


@dataclass
class Solution:
    poses: np.ndarray
    iterations: int
    chi2_start: float
    chi2_end: float


def optimize(poses: np.ndarray, edges: Edges, *, cauchy: float = 1.0, iterations: int = 20,
             tolerance: float = 1e-6) -> Solution:
    """Least-squares poses for ``edges``, starting from ``(N, 3)`` ``poses``; node 0 stays fixed.

    ``cauchy`` is the kernel's width ``c`` in units of the Mahalanobis distance (robust edges only).
    Iterates until the largest update is below ``tolerance`` (metres / radians).
    """
    x = np.array(poses, dtype=np.float64, copy=True)
    n = x.shape[0]
    if n < 2 or len(edges) == 0:
        return Solution(x, 0, 0.0, 0.0)
    # the sparsity pattern is the edges': the row / column indices of the 9 entries of each
    # edge's blocks (i, i), (i, j), (j, i), (j, j), and the entries of i and j in the gradient
    rr = np.repeat(np.arange(3), 3)
    cc = np.tile(np.arange(3), 3)
    bi, bj = 3 * edges.i, 3 * edges.j
    rows = np.concatenate([bi[:, None] + rr, bi[:, None] + rr, bj[:, None] + rr,
                           bj[:, None] + rr]).ravel()
    cols = np.concatenate([bi[:, None] + cc, bj[:, None] + cc, bi[:, None] + cc,
                           bj[:, None] + cc]).ravel()
    gi_at = (bi[:, None] + np.arange(3)).ravel()
    gj_at = (bj[:, None] + np.arange(3)).ravel()
    c2 = cauchy * cauchy

    def cost(s: np.ndarray) -> float:
        rob = edges.robust
        return float(np.sum(np.where(rob, c2 * np.log1p(s / c2), s)))

    start = cost(chi2(x, edges))
    it = 0
    for it in range(1, iterations + 1):
        e = edge_errors(x, edges)
        s = np.einsum("ea,eab,eb->e", e, edges.info, e)
        w = np.where(edges.robust, 1.0 / (1.0 + s / c2), 1.0)  # IRLS weight of the Cauchy kernel
        om = edges.info * w[:, None, None]
        a, b = _jacobians(x, edges)
        at_om = np.einsum("eba,ebc->eac", a, om)
        bt_om = np.einsum("eba,ebc->eac", b, om)
        hii = np.einsum("eab,ebc->eac", at_om, a)
        hij = np.einsum("eab,ebc->eac", at_om, b)
        hjj = np.einsum("eab,ebc->eac", bt_om, b)
        gi = np.einsum("eab,eb->ea", at_om, e)
        gj = np.einsum("eab,eb->ea", bt_om, e)
        vals = np.concatenate([hii.reshape(-1, 9), hij.reshape(-1, 9),
                               np.transpose(hij, (0, 2, 1)).reshape(-1, 9), hjj.reshape(-1, 9)]).ravel()
        h = sp.coo_matrix((vals, (rows, cols)), shape=(3 * n, 3 * n)).tocsr()
        g = np.zeros(3 * n)
        np.add.at(g, gi_at, gi.ravel())
        np.add.at(g, gj_at, gj.ravel())
        # hold node 0: solve for the others only
        dx = np.zeros(3 * n)
        dx[3:] = spla.spsolve(h[3:, 3:].tocsc(), -g[3:])
        x += dx.reshape(n, 3)
        x[:, 2] = wrap_angle(x[:, 2])
        if np.max(np.abs(dx)) < tolerance:
            break
    return Solution(x, it, start, cost(chi2(x, edges)))
