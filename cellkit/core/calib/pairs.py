"""Camera-pair graph: co-visibility, a stereo pose per edge, the best spanning tree and chained poses.

Edge estimate: `cellkit.core.calib.stereo.estimate_pair` (robust start, then a joint least-squares fit of
the relative pose and the board poses with the intrinsics fixed).

Tree.  The shortest-path tree from the reference camera with edge cost 1 / n_shared: the variance of
a relative pose from n sets falls like 1 / n and chaining adds variances, so every camera gets the
chain of least accumulated variance (a maximum-weight spanning tree can hang a camera at the end of a
long chain of well-covered edges).  Equal costs go to the lower pair RMS.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.calibration import PairResult
from cellkit.core.errors import CalibrationError, DisconnectedGraphError
from cellkit.core.calib.intrinsics import IntrinsicsResult, estimate_board_poses
from cellkit.core.calib.observations import Observations
from cellkit.core.calib.stereo import PairPose, estimate_pair, fit_board_poses

Edge = tuple[str, str]
__all__ = ["PairGraph", "PairPose", "RigInit", "chain_poses", "estimate_pair", "initial_rig", "normalise_edges",
           "pair_graph", "shared_views", "spanning_tree"]


@dataclass(frozen=True)
class PairGraph:
    """Cameras as nodes, shared sets and a stereo pose per edge.

    Parameters
    ----------
    cameras : tuple of str
    shared : ndarray, shape (C, C), int
        Sets in which both cameras saw the board, whole or in part (diagonal: sets each camera saw).
    edges : tuple of PairPose
        One per pair with at least ``min_shared`` shared sets, ``a`` before ``b`` in camera order;
        disabled edges are estimated too (for display) and marked ``enabled=False``.
    disabled : frozenset of (str, str)
        Edges the user switched off, each in camera order.
    min_shared : int
    """

    cameras: tuple[str, ...]
    shared: np.ndarray
    edges: tuple[PairPose, ...]
    disabled: frozenset = frozenset()
    min_shared: int = 3

    @property
    def pairs(self) -> tuple[PairResult, ...]:
        """The `PairResult` of every estimated edge."""
        return tuple(e.pair for e in self.edges)

    def pair_poses(self) -> dict[Edge, tuple[np.ndarray, np.ndarray]]:
        """{(a, b): (R_ab, t_ab)} for every estimated edge."""
        return {(e.pair.a, e.pair.b): (e.R, e.t) for e in self.edges}


@dataclass(frozen=True)
class RigInit:
    """Initial rig for the global refinement, in the reference camera's frame.

    Parameters
    ----------
    cameras : tuple of str
    R : ndarray, shape (C, 3, 3)
        World-to-camera rotations, x_cam = R x_world + t.
    t : ndarray, shape (C, 3), mm
    board_R : ndarray, shape (S, 3, 3)
        Board-to-world pose of each set (NaN for sets no camera saw).
    board_t : ndarray, shape (S, 3), mm
    graph : PairGraph
    tree : tuple of (str, str)
        (parent, child) edges the poses were chained along, parents first.
    """

    cameras: tuple[str, ...]
    R: np.ndarray
    t: np.ndarray
    board_R: np.ndarray
    board_t: np.ndarray
    graph: PairGraph
    tree: tuple[Edge, ...]

    @property
    def pairs(self) -> tuple[PairResult, ...]:
        return self.graph.pairs

    @property
    def tree_names(self) -> tuple[Edge, ...]:
        """Same as ``tree`` (edges are camera names)."""
        return self.tree


def shared_views(seen: np.ndarray) -> np.ndarray:
    """Co-visibility counts.

    Parameters
    ----------
    seen : ndarray, shape (C, S), bool
        Camera c has a view of the board in set s, whole or partial (`Observations.seen`: at least 4
        corners); a partial view counts as much as a whole one.

    Returns
    -------
    ndarray, shape (C, C), int
        Sets seen by both cameras; the diagonal counts each camera's sets.
    """
    s = np.asarray(seen, dtype=np.int64)
    return s @ s.T


def pair_graph(
    observations: Observations,
    board: Board,
    intrinsics: Sequence[IntrinsicsResult],
    disabled: Iterable[Edge] = frozenset(),
    min_shared: int = 3,
) -> PairGraph:
    """Shared-set counts and a stereo pose for every pair with at least ``min_shared`` shared sets.

    Parameters
    ----------
    observations : Observations
        Corners (C, S, P, 2).
    board : Board
    intrinsics : sequence of IntrinsicsResult, one per camera in observation order
    disabled : iterable of (str, str)
        Pairs the user switched off (either order).
    min_shared : int

    Returns
    -------
    PairGraph
    """
    names = observations.cameras
    off = normalise_edges(disabled, names)
    shared = shared_views(observations.seen)
    poses = [estimate_board_poses(observations.corners[c], board, intrinsics[c].K, intrinsics[c].dist)[:2]
             for c in range(len(names))]
    edges = []
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if shared[i, j] < min_shared:
                continue
            try:
                edges.append(estimate_pair(
                    observations.corners[i], observations.corners[j], board, intrinsics[i], intrinsics[j],
                    (names[i], names[j]), poses_a=poses[i], poses_b=poses[j], enabled=(names[i], names[j]) not in off,
                ))
            except CalibrationError:
                continue  # too few sets with a pose in both cameras: no edge (the tree reports what it cannot reach)
    return PairGraph(tuple(names), shared, tuple(edges), off, min_shared)


def normalise_edges(edges: Iterable[Edge], cameras: Sequence[str]) -> frozenset:
    """Edges as (a, b) in camera order; CalibrationError for an unknown camera name."""
    out = set()
    for a, b in edges:
        for n in (a, b):
            if n not in cameras:
                raise CalibrationError(f"pair ({a}, {b}) names an unknown camera {n!r} (cameras: {', '.join(cameras)})")
        out.add((a, b) if cameras.index(a) < cameras.index(b) else (b, a))
    return frozenset(out)


def spanning_tree(graph: PairGraph, reference: str, disabled: Iterable[Edge] = frozenset()) -> list[Edge]:
    """Shortest-path tree from ``reference`` over the enabled edges (cost 1 / n_shared, module notes).

    Parameters
    ----------
    graph : PairGraph
    reference : str
        The root (world frame) camera.
    disabled : iterable of (str, str)
        Edges to leave out on top of ``graph.disabled``.

    Returns
    -------
    list of (parent, child)
        In the order the children were reached, so parents come before their children.

    Raises
    ------
    DisconnectedGraphError
        Not every camera is reachable; names the cameras of each component.
    """
    names = graph.cameras
    if reference not in names:
        raise CalibrationError(f"reference camera {reference!r} is not in the rig (cameras: {', '.join(names)})")
    off = graph.disabled | normalise_edges(disabled, names)
    adjacency: dict[str, list[tuple[float, float, str]]] = {n: [] for n in names}
    for e in graph.edges:
        if (e.pair.a, e.pair.b) in off or not np.isfinite(e.pair.rms_px):
            continue
        cost = 1.0 / e.pair.n_shared
        adjacency[e.pair.a].append((cost, e.pair.rms_px, e.pair.b))
        adjacency[e.pair.b].append((cost, e.pair.rms_px, e.pair.a))
    best: dict[str, tuple[float, float]] = {reference: (0.0, 0.0)}
    parent: dict[str, str] = {}
    done: list[str] = []
    heap = [(0.0, 0.0, reference)]
    while heap:
        cost, rms, node = heapq.heappop(heap)
        if node in done:
            continue
        done.append(node)
        for c, r, nxt in adjacency[node]:
            cand = (cost + c, rms + r)
            if nxt not in done and (nxt not in best or cand < best[nxt]):
                best[nxt], parent[nxt] = cand, node
                heapq.heappush(heap, (*cand, nxt))
    if len(done) < len(names):
        raise DisconnectedGraphError(_components(names, adjacency))
    return [(parent[n], n) for n in done[1:]]


def chain_poses(
    tree: Sequence[Edge],
    pair_poses: Mapping[Edge, tuple[np.ndarray, np.ndarray]],
    reference: str,
    cameras: Sequence[str] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera poses chained along the tree: T_ref->cn = T_ck->cn ... T_ref->c2 (world = reference).

    Parameters
    ----------
    tree : sequence of (parent, child), parents first
    pair_poses : mapping (a, b) -> (R_ab (3, 3), t_ab (3,))
        x_b = R_ab x_a + t_ab; an edge stored as (child, parent) is inverted.
    reference : str
    cameras : sequence of str, optional
        Output order; the reference then the tree's children by default.

    Returns
    -------
    R : ndarray, shape (C, 3, 3)
    t : ndarray, shape (C, 3), mm
        NaN for cameras the tree does not reach.
    """
    cameras = list(cameras) if cameras is not None else [reference] + [c for _, c in tree]
    world = {reference: (np.eye(3), np.zeros(3))}
    for p, c in tree:
        if (p, c) in pair_poses:
            R_pc, t_pc = (np.asarray(v, dtype=np.float64) for v in pair_poses[(p, c)])
        else:
            R_cp, t_cp = (np.asarray(v, dtype=np.float64) for v in pair_poses[(c, p)])
            R_pc, t_pc = R_cp.T, -R_cp.T @ t_cp
        R_p, t_p = world[p]
        world[c] = (R_pc @ R_p, R_pc @ t_p + t_pc)
    R = np.full((len(cameras), 3, 3), np.nan)
    t = np.full((len(cameras), 3), np.nan)
    for i, n in enumerate(cameras):
        if n in world:
            R[i], t[i] = world[n]
    return R, t


def initial_rig(
    observations: Observations,
    board: Board,
    intrinsics: Sequence[IntrinsicsResult],
    reference: str,
    disabled_pairs: frozenset = frozenset(),
    min_shared: int = 3,
) -> RigInit:
    """Pair graph, spanning tree, chained camera poses and a world pose per set: the refinement's start.

    Each set's board pose starts from the camera in which the board looks largest (the most precise
    single-view pose), mapped into the world through that camera's chained pose, and is then fitted to
    every camera that saw it with the chained poses fixed (`cellkit.core.calib.stereo.fit_board_poses`).

    Parameters
    ----------
    observations : Observations
    board : Board
    intrinsics : sequence of IntrinsicsResult, one per camera in observation order
    reference : str
    disabled_pairs : frozenset of (str, str)
    min_shared : int
        Fewest shared sets for an edge.

    Returns
    -------
    RigInit

    Raises
    ------
    CalibrationError
        A camera never saw the whole board in a set, or ``reference`` is unknown.
    DisconnectedGraphError
        The enabled edges do not connect every camera.
    """
    names = observations.cameras
    if reference not in names:
        raise CalibrationError(f"reference camera {reference!r} is not in the rig (cameras: {', '.join(names)})")
    seen = observations.seen
    blind = [n for n, s in zip(names, seen) if not s.any()]
    if blind:
        raise CalibrationError(f"camera {', '.join(repr(n) for n in blind)} never saw the board in a synchronised set")
    graph = pair_graph(observations, board, intrinsics, disabled_pairs, min_shared)
    tree = spanning_tree(graph, reference)
    R, t = chain_poses(tree, graph.pair_poses(), reference, names)
    board_R, board_t = _board_world_poses(observations, board, intrinsics, R, t)
    return RigInit(tuple(names), R, t, board_R, board_t, graph, tuple(tree))


def _board_world_poses(observations, board, intrinsics, R, t):
    corners = observations.corners
    n_sets = corners.shape[1]
    x, y = corners[..., 0], corners[..., 1]
    # board size in px^2 per view: the bounding box of the corners it saw (partial views too)
    with np.errstate(invalid="ignore"):
        area = (np.nanmax(np.where(np.isfinite(x), x, -np.inf), axis=-1) - np.nanmin(np.where(np.isfinite(x), x, np.inf), axis=-1)) \
            * (np.nanmax(np.where(np.isfinite(y), y, -np.inf), axis=-1) - np.nanmin(np.where(np.isfinite(y), y, np.inf), axis=-1))
    area = np.where(observations.seen & np.isfinite(area), area, -1.0)
    best = np.argmax(area, axis=0)
    board_R = np.full((n_sets, 3, 3), np.nan)
    board_t = np.full((n_sets, 3), np.nan)
    for cam in np.unique(best):
        sets = np.flatnonzero((best == cam) & (area[cam] > 0))
        Rc, tc, _ = estimate_board_poses(corners[cam, sets], board, intrinsics[cam].K, intrinsics[cam].dist)
        board_R[sets] = R[cam].T @ Rc
        board_t[sets] = (tc - t[cam]) @ R[cam]
    K = np.stack([i.K for i in intrinsics])
    dist = np.stack([i.dist for i in intrinsics])
    return fit_board_poses(corners, board, K, dist, R, t, board_R, board_t)


def _components(names, adjacency) -> list[list[str]]:
    left, comps = list(names), []
    while left:
        stack, comp = [left[0]], {left[0]}
        while stack:
            for _, _, nxt in adjacency[stack.pop()]:
                if nxt not in comp:
                    comp.add(nxt)
                    stack.append(nxt)
        comps.append([n for n in names if n in comp])
        left = [n for n in left if n not in comp]
    return sorted(comps, key=len, reverse=True)
