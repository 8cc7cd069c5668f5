"""The search graph of one map version: every successor, cost and check computed once, vectorised.

A state is (centroid i, sign of n, sign of b): n = sn * n_c[i], b = sb * b_c[i] with the
manifold's canonical vectors. Its node id is ``4 i + 2 [sn < 0] + [sb < 0]``. The paper's four
displacements from p_i are +-delta_l b and +-delta_a (b x n); in canonical terms they are
+-delta_l b_c and +-delta_a m_c with m_c = b_c x n_c, so per centroid there are just four
targets ("directions" 0..3 = +b_c, -b_c, +m_c, -m_c), whatever the sign bits. For each
(centroid, direction) this module computes once:

* the projection: the nearest traversable centroid j of the displaced point (k-d tree);
* validity: j != i (the step left the voxel), j collision-free (no obstacle centroid closer
  than r_robot), and the branch-transition test: a switch (|b_c[i].b_c[j]| < gamma) is kept
  only if |m_c[i].b_c[j]| < epsilon (the docking constraint; sign-free, so per centroid);
* orientation: b keeps b_t.b_t+1 > 0 (paper); where that dot is a tie (|dot| < 0.25, a turn
  of more than ~75 degrees, as at a 90-degree pitch-over, where its sign is noise) b takes the
  sign that keeps b x n on its side (the robot pitches about its transverse axis, it does not
  turn around). n is outwards (``normal_sign="outward"``, default): the robot is always outside
  the stem, and the paper's continuity rule n_t.n_t+1 > 0 carries n inwards for the rest of the
  path wherever PCA normals swing through a concave crease (seen at the 90-degree junction);
  ``"continuity"`` is the paper's rule;
* the cost ||p_j - p_i|| and the action magnitude (metres along b, or the normal's rotation).

Then every node's four primitive successors (UP, DOWN, LEFT, RIGHT) are tabulated, so a search
is plain list indexing. No I/O.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from services.planner.config import SearchConfig
from services.planner.manifold import Manifold

PRIMITIVES = ("UP", "DOWN", "LEFT", "RIGHT")
RADIUS_MIN_M, RADIUS_MAX_M = 0.0035, 0.05  # a turn's stem radius: the thinnest stem climbed (7 mm) .. a trunk
_TIE = 0.25  # |dot| below this (> ~75 deg) is a tie for the paper's sign test


def _sign(x: np.ndarray) -> np.ndarray:
    return np.where(x < 0, -1, 1)


def node_id(i: int, sn: int, sb: int) -> int:
    """Node id of centroid ``i`` with normal sign ``sn`` and heading sign ``sb`` (each +-1)."""
    return 4 * int(i) + (2 if sn < 0 else 0) + (1 if sb < 0 else 0)


def node_parts(node: int) -> tuple[int, int, int]:
    """(centroid, sn, sb) of a node id."""
    return node >> 2, (-1 if node & 2 else 1), (-1 if node & 1 else 1)


class StateGraph:
    """Successor tables for one manifold and one obstacle set."""

    def __init__(self, manifold: Manifold, obstacles: np.ndarray, resolution: float,
                 config: SearchConfig | None = None) -> None:
        self.config = cfg = config or SearchConfig()
        self.manifold = manifold
        self.resolution = float(resolution)
        p, n_c, b_c = manifold.points, manifold.normals, manifold.headings
        m_c = np.cross(b_c, n_c)
        m_c /= np.maximum(np.linalg.norm(m_c, axis=1, keepdims=True), 1e-12)
        self.transverse = m_c
        num = len(p)
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        self.obstacle_tree = cKDTree(obstacles) if len(obstacles) else None
        if self.obstacle_tree is not None and num:
            d_obs, _ = self.obstacle_tree.query(p, distance_upper_bound=max(cfg.r_robot, 1e-9))
            self.free = d_obs >= cfg.r_robot
        else:
            self.free = np.ones(num, dtype=bool)

        dl = cfg.delta_l_voxels * self.resolution
        da = cfg.delta_a_voxels * self.resolution
        disp = np.stack([dl * b_c, -dl * b_c, da * m_c, -da * m_c], axis=1)  # (N, 4, 3)
        if num:
            _, succ = manifold.tree.query((p[:, None, :] + disp).reshape(-1, 3), workers=-1)
            succ = succ.reshape(num, 4)
        else:
            succ = np.zeros((0, 4), dtype=np.int64)
        here = np.arange(num)[:, None]
        step = p[succ] - p[:, None, :]
        cost = np.linalg.norm(step, axis=2)
        db = np.einsum("nj,nkj->nk", b_c, b_c[succ])
        dn = np.einsum("nj,nkj->nk", n_c, n_c[succ])
        dm = np.einsum("nj,nkj->nk", m_c, m_c[succ])
        switch = np.abs(db) < cfg.gamma
        docking = np.abs(np.einsum("nj,nkj->nk", m_c, b_c[succ])) < cfg.epsilon
        self.switch = switch
        self.refused_docking = switch & ~docking
        valid = (succ != here) & self.free[succ] & ~self.refused_docking
        self.succ = np.where(valid, succ, -1)
        self.cost = cost
        self.dot_b, self.dot_n, self.dot_m = db, dn, dm
        # UP/DOWN: the travel along b to the projected successor (what the robot must drive to
        # land there), at least a quarter voxel so that no action is a no-op
        along = np.maximum(np.abs(np.einsum("nj,nkj->nk", b_c, step)), 0.25 * self.resolution)
        turn = np.arccos(np.clip(np.abs(dn), -1.0, 1.0))
        # The stem radius a turn is made about, from the normals' rotation over each step: one
        # edge's rotation is noise-dominated on a sparse live map (up to 90 deg for a 7.5 mm
        # step), so the radius is the median over the node's LEFT/RIGHT steps and then over its
        # 16 nearest nodes. Where the normals did not turn measurably (< 0.01 rad: noise, a flat
        # patch) a step counts at the radius of the widest stem the robot climbs. The yaw's
        # magnitude is the step over that radius: never 0, never a 90-degree spike, and the
        # angle SLAM's command odometry expects for the arc the bridge drives (docs/planner.md).
        edge_r = np.where(turn > 0.01, cost / np.maximum(turn, 1e-9), cfg.yaw_radius_fallback)
        node_r = np.median(edge_r[:, 2:], axis=1) if num else np.zeros(0)
        if num > 1:
            _, near = manifold.tree.query(p, k=min(16, num))
            node_r = np.median(node_r[near], axis=1)
        self.radius = np.clip(node_r, RADIUS_MIN_M, RADIUS_MAX_M)
        turn = cost / np.maximum(self.radius[:, None], 1e-9) if num else turn
        self.magnitude = np.where(np.arange(4) < 2, along, turn)
        self._tabulate()

    def __len__(self) -> int:
        return 4 * len(self.manifold)

    def _tabulate(self) -> None:
        """Node-level tables: successor node and cost of each primitive (-1 = none)."""
        num = len(self.manifold)
        nodes = np.arange(4 * num)
        i = nodes >> 2
        sn = np.where(nodes & 2, -1, 1)
        sb = np.where(nodes & 1, -1, 1)
        # direction index of each primitive for each node (see module docstring)
        up = np.where(sb > 0, 0, 1)
        left = np.where(sb * sn > 0, 2, 3)
        dirs = np.stack([up, 1 - up, left, 5 - left], axis=1)  # UP, DOWN, LEFT, RIGHT
        j = self.succ[i[:, None], dirs]
        sn2, sb2 = self._successor_signs(sn[:, None], sb[:, None], i[:, None], dirs)
        nxt = 4 * j + np.where(sn2 < 0, 2, 0) + np.where(sb2 < 0, 1, 0)
        self.node_succ = np.where(j >= 0, nxt, -1)
        self.node_cost = self.cost[i[:, None], dirs]
        self.node_dirs = dirs
        self._lists: tuple[list, list] | None = None

    def _successor_signs(self, sn, sb, i, dirs):
        """Sign bits of each successor (see the module docstring, "orientation")."""
        db = self.dot_b[i, dirs]
        dn = self.dot_n[i, dirs]
        dm = self.dot_m[i, dirs]
        if self.config.normal_sign == "outward":
            sn2 = np.ones_like(sn * dn, dtype=np.int64)
        else:  # the paper's continuity rule n_t . n_t+1 > 0; a tie keeps the sign bit
            sn2 = np.where(np.abs(dn) >= _TIE, sn * _sign(dn), sn)
        # b: the paper's b_t . b_t+1 > 0; a tie keeps b x n on its side (m_t . m_t+1 > 0)
        sb2 = np.where(np.abs(db) >= _TIE, sb * _sign(db), sb * sn * sn2 * _sign(dm))
        return sn2, sb2

    def lists(self) -> tuple[list, list]:
        """The node tables as Python lists (built once): the A* loop indexes them directly."""
        if self._lists is None:
            self._lists = (self.node_succ.tolist(), self.node_cost.tolist())
        return self._lists

    def state(self, node: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, n, b) of a node."""
        i, sn, sb = node_parts(node)
        m = self.manifold
        return m.points[i], sn * m.normals[i], sb * m.headings[i]

    def magnitude_of(self, node: int, primitive: int) -> float:
        """The robot action's magnitude for ``primitive`` from ``node``: metres or radians."""
        i = node >> 2
        return float(self.magnitude[i, self.node_dirs[node, primitive]])

    def radius_of(self, node: int, primitive: int) -> float:
        """LEFT/RIGHT: the stem radius the turn is made about (the magnitude is the step's length
        over it), so that the bridge drives the yaw wheels exactly the step's length along the
        bark and the robot lands on the successor whatever the stem's thickness; 0 for UP/DOWN."""
        if primitive < 2:
            return 0.0
        return float(self.radius[node >> 2])
