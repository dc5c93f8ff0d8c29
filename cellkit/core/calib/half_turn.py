"""Settling the half turn of a checkerboard that looks the same after one (8 x 6, 7 x 5, ...) by geometry.

Such a board's corners are ordered in each image by ROS camera_calibration's rule (corner 0 above the
last one, `cellkit.core.calib.detection.grid.order_corners`), which two cameras that see the board from
different sides or roll angles apply differently. Within one camera that is harmless: a view's board pose
is free, so intrinsics need nothing. Across cameras the orders of one set must agree, and a view in the
other order reads as the board turned by 180 degrees about its normal. So, per camera pair, the relative
pose implied by each shared set in either order is computed from the per-view board poses, the pose most
sets agree with (in one order or the other) is the pair's consensus, and each set's relative order is the
one that agrees with it. Per set those pairwise orders are chained over the cameras that see the board;
a view whose orders contradict the others', or that fits the consensus in neither order, is left out
with the reason.

Reversing a view's corners (corner i <-> corner P-1-i) is the half turn: board point x maps to c - x in
the board plane (c the far corner), so the pose (R, t) becomes (R F, t + R c) with F = diag(-1, -1, 1).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cellkit.core.calib.board import Board
from cellkit.core.calib.intrinsics import estimate_board_poses
from cellkit.core.calib.observations import Observations

#: a set agrees with a pair's consensus within this rotation (degrees; the two orders are 180 deg apart, and
#: a small face-on board's single-view pose can be off by tens of degrees) ...
ROTATION_TOL_DEG = 25.0
#: ... and this translation, as a fraction of the consensus baseline (plus two squares)
TRANSLATION_TOL = 0.2
_FLIP = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True)
class HalfTurns:
    """The half turns settled for every view of a session.

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px
        The corners with the turned views reversed and the left-out views NaN.
    turned : ndarray, shape (C, S), bool
        Views whose corner order was reversed.
    left_out : ndarray, shape (C, S), bool
        Views that geometry could not settle (NaN in ``corners``).
    reasons : dict of (int, int) -> str
        Why each left-out view (camera index, set index) was left out.
    unsettled_pairs : tuple of (int, int)
        Camera pairs whose shared sets fit both orders equally (the board never turned or moved enough
        between them): they settle no order (other pairs of the same sets may), and where nothing else
        does, the pair's pose may be off by a half turn.
    """

    corners: np.ndarray
    turned: np.ndarray
    left_out: np.ndarray
    reasons: dict
    unsettled_pairs: tuple = ()

    @property
    def n_turned(self) -> int:
        return int(self.turned.sum())


def turn_pose(R: np.ndarray, t: np.ndarray, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """The board pose of a view whose corner order is reversed.

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)
        Board -> camera rotations, x_cam = R x_board + t.
    t : ndarray, shape (..., 3), board units
    board : Board

    Returns
    -------
    R_turned, t_turned : ndarray, shapes (..., 3, 3) and (..., 3)
    """
    far = board.object_points()[-1]
    return R @ _FLIP, t + np.einsum("...ij,j->...i", R, far)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle of Ra^T Rb, degrees; shapes (..., 3, 3)."""
    cos = (np.einsum("...ij,...ij->...", Ra, Rb) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _pair_orders(Ra, ta, Rb, tb, board: Board) -> tuple[np.ndarray, np.ndarray, bool]:
    """Relative order (0 same, 1 reversed in b) of each shared set of one pair, and which sets fit.

    Ra, Rb : (N, 3, 3); ta, tb : (N, 3): board poses of the N shared sets in cameras a and b.
    Returns (order (N,) int, fits (N,) bool, settled bool).
    """
    Rb_turned, tb_turned = turn_pose(Rb, tb, board)
    cand_R = np.stack([Rb @ np.swapaxes(Ra, -1, -2), Rb_turned @ np.swapaxes(Ra, -1, -2)])  # (2, N, 3, 3)
    cand_t = np.stack([tb - np.einsum("nij,nj->ni", cand_R[0], ta), tb_turned - np.einsum("nij,nj->ni", cand_R[1], ta)])
    slack = 2.0 * board.square_mm
    # every candidate is a hypothesis; a set supports it when one of its two orders lies close to it
    hyp_R, hyp_t = cand_R.reshape(-1, 3, 3), cand_t.reshape(-1, 3)
    ang = _angle_deg(hyp_R[:, None, None], cand_R[None])  # (H, 2, N)
    dist = np.linalg.norm(hyp_t[:, None, None] - cand_t[None], axis=-1)
    close = (ang < ROTATION_TOL_DEG) & (dist < TRANSLATION_TOL * np.linalg.norm(hyp_t, axis=-1)[:, None, None] + slack)
    support = close.any(axis=1)  # (H, N)
    # ties in support go to the hypothesis its supporters lie closest to (a set central to the consensus)
    nearest = np.where(close, ang, np.inf).min(axis=1)
    score = support.sum(axis=1) - 1e-3 * np.where(support, nearest, 0.0).sum(axis=1) / np.maximum(support.sum(axis=1), 1)
    best = int(np.argmax(score))
    order = np.where(close[best, 0], 0, 1)  # the two orders are 180 deg apart: never both close
    # another hypothesis as well supported that orders some set differently: geometry cannot tell
    rival = [h for h in range(len(hyp_R)) if support[h].sum() >= support[best].sum()
             and np.any(np.where(close[h, 0], 0, 1)[support[h] & support[best]] != order[support[h] & support[best]])]
    return order.astype(int), support[best], not rival


def _known_orders(Ra, Rb, relative: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Orders of a pair's shared sets against its known relative rotation (b from a): as `_pair_orders`."""
    ang = np.stack([_angle_deg(Rb @ np.swapaxes(Ra, -1, -2), relative), _angle_deg(Rb @ _FLIP @ np.swapaxes(Ra, -1, -2), relative)])
    return np.argmin(ang, axis=0).astype(int), ang.min(axis=0) < ROTATION_TOL_DEG, True


def settle_half_turns(corners: np.ndarray, board: Board, board_R: np.ndarray, board_t: np.ndarray,
                      rig_R: np.ndarray | None = None) -> HalfTurns:
    """Make the corner order of a half-turn-symmetric board agree across the cameras of every set.

    Parameters
    ----------
    corners : ndarray, shape (C, S, P, 2), px; NaN = unseen
    board : Board
        A board with ``is_ambiguous``; any other board is returned as it is.
    board_R : ndarray, shape (C, S, 3, 3), or None
        Board -> camera rotation of each view in its detected order (NaN where no pose); None with a
        board that is not ambiguous.
    board_t : ndarray, shape (C, S, 3), board units
    rig_R : ndarray, shape (C, 3, 3), optional
        World -> camera rotations of a calibrated rig: each pair's relative rotation is then known instead
        of found by consensus (held-out sets scored against a calibration).

    Returns
    -------
    HalfTurns
    """
    corners = np.asarray(corners, dtype=np.float64)
    n_cam, n_sets = corners.shape[:2]
    turned = np.zeros((n_cam, n_sets), bool)
    left_out = np.zeros((n_cam, n_sets), bool)
    if not board.is_ambiguous or n_cam < 2 or board_R is None:
        return HalfTurns(corners.copy(), turned, left_out, {})
    posed = np.isfinite(board_R).all(axis=(-1, -2)) & np.isfinite(board_t).all(axis=-1)
    # relative[(a, b)][s] = order of b relative to a in set s (absent where unknown)
    relative: dict[tuple[int, int], dict[int, int]] = {}
    misfits: dict[tuple[int, int], list[int]] = {}
    unsettled = []
    for a in range(n_cam):
        for b in range(a + 1, n_cam):
            shared = np.flatnonzero(posed[a] & posed[b])
            if rig_R is not None and shared.size:
                order, fits, settled = _known_orders(board_R[a, shared], board_R[b, shared], rig_R[b] @ rig_R[a].T)
            elif shared.size < 2:
                continue  # one shared set fits either order: nothing to agree with
            else:
                order, fits, settled = _pair_orders(board_R[a, shared], board_t[a, shared], board_R[b, shared],
                                                    board_t[b, shared], board)
            if not settled:
                unsettled.append((a, b))
                continue
            relative[(a, b)] = {int(s): int(o) for s, o, f in zip(shared, order, fits) if f}
            misfits[(a, b)] = [int(s) for s, f in zip(shared, fits) if not f]
    reasons: dict[tuple[int, int], str] = {}
    for s in range(n_sets):
        cams = [c for c in range(n_cam) if posed[c, s]]
        flips, dropped = _chain_set(s, cams, relative, misfits)
        for c, why in dropped.items():
            left_out[c, s] = True
            reasons[(c, s)] = why
        if flips and 2 * sum(flips.values()) > len(flips):  # keep most views as detected
            flips = {c: 1 - f for c, f in flips.items()}
        for c, f in flips.items():
            turned[c, s] = bool(f)
    out = corners.copy()
    out[turned] = out[turned][:, ::-1]
    out[left_out] = np.nan
    return HalfTurns(out, turned, left_out, reasons, tuple(unsettled))


def _chain_set(s: int, cams: list[int], relative: dict, misfits: dict) -> tuple[dict[int, int], dict[int, str]]:
    """Orders of one set's views from the pairwise orders, dropping the views that contradict them.

    Returns (order per kept camera, reason per dropped camera).
    """
    dropped: dict[int, str] = {}
    while True:
        kept = [c for c in cams if c not in dropped]
        edges = [(a, b, relative[(a, b)][s]) for a in kept for b in kept if (a, b) in relative and s in relative[(a, b)]]
        misfit = {c: [b if a == c else a for (a, b), sets in misfits.items() if s in sets and c in (a, b)
                      and a in kept and b in kept] for c in kept}
        flips = _spread(kept, edges)
        bad = {c: 0 for c in kept}
        for a, b, o in edges:
            if flips[a] ^ flips[b] != o:
                bad[a] += 1
                bad[b] += 1
        for c in kept:
            bad[c] += len(misfit[c])
        worst = max(kept, key=lambda c: (bad[c], -sum(c in e[:2] for e in edges)), default=None)
        if worst is None or bad[worst] == 0:
            return flips, dropped
        # the view that contradicts the most pairs goes (on a tie, the one with the fewest agreeing pairs)
        if misfit[worst]:
            dropped[worst] = (f"set {s}: its board pose fits the other cameras' consensus in neither corner order "
                              "(the board looks the same after a half turn)")
        else:
            dropped[worst] = (f"set {s}: its corner order contradicts the other cameras' views of the same set "
                              "(the board looks the same after a half turn)")


def _spread(cams: list[int], edges: list[tuple[int, int, int]]) -> dict[int, int]:
    """Orders over a set's cameras by breadth-first search along the pairwise orders (0 at each root)."""
    flips: dict[int, int] = {}
    neighbours: dict[int, list[tuple[int, int]]] = {c: [] for c in cams}
    for a, b, o in edges:
        neighbours[a].append((b, o))
        neighbours[b].append((a, o))
    for root in sorted(cams, key=lambda c: -len(neighbours[c])):
        if root in flips:
            continue
        flips[root] = 0
        queue = [root]
        while queue:
            c = queue.pop(0)
            for n, o in neighbours[c]:
                if n not in flips:
                    flips[n] = flips[c] ^ o
                    queue.append(n)
    return flips


#: a pair of captures constrains their relative order only when its two candidate angles differ by this (deg)
MOTION_MARGIN_DEG = 3.0


def settle_half_turns_by_motion(board: Board, board_R: np.ndarray, robot_R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corner orders of one hand-eye camera's views that agree with the robot's motion.

    Between two captures, the camera's motion relative to the board and the robot's motion are the same
    rotation seen in two frames (AX = XB), so their rotation angles agree; a view in the other order reads
    as the board turned by 180 degrees, which changes that angle. Each pair of captures whose two
    candidate angles differ by more than `MOTION_MARGIN_DEG` says whether the two views share an order;
    the orders that agree with most pairs are kept, and views that disagree with most of their pairs are
    left out.

    Parameters
    ----------
    board : Board
    board_R : ndarray, shape (V, 3, 3)
        Board -> camera rotation of each view in its detected order.
    robot_R : ndarray, shape (V, 3, 3)
        The robot pose's rotation at each capture (either direction: only relative angles are used).

    Returns
    -------
    turned : ndarray, shape (V,), bool
        Views whose corner order is to be reversed (`turn_pose` for their poses).
    left_out : ndarray, shape (V,), bool
        Views whose order the robot's motion could not settle.
    """
    n = len(board_R)
    turned = np.zeros(n, bool)
    left_out = np.zeros(n, bool)
    if not board.is_ambiguous or n < 3:
        return turned, left_out
    robot = _angle_deg(robot_R[:, None], robot_R[None])  # (V, V)
    same = _angle_deg(board_R[:, None], board_R[None])
    turned_R = board_R @ _FLIP
    other = _angle_deg(board_R[:, None], turned_R[None])  # view j in the other order
    err_same, err_other = np.abs(same - robot), np.abs(other - robot)
    decisive = np.abs(err_same - err_other) > MOTION_MARGIN_DEG
    np.fill_diagonal(decisive, False)
    differ = err_other < err_same  # (V, V): the pair's orders differ
    # each view as the root in turn: its pairs give every other view's order; the best-agreeing root wins
    best, best_agree, best_root = None, -1, 0
    for root in range(n):
        f = np.where(decisive[root], differ[root], False)
        agree = int(np.sum(decisive & ((f[:, None] ^ f[None]) == differ)))
        if agree > best_agree:
            best, best_agree, best_root = f, agree, root
    # a view the root's pairs do not decide takes the order most of its decisive pairs with decided views give
    decided = decisive[best_root].copy()
    decided[best_root] = True
    for v in np.flatnonzero(~decided):
        voters = decisive[v] & decided
        if voters.any():
            best[v] = np.mean(best[voters] ^ differ[v, voters]) > 0.5
    consistent = decisive & ((best[:, None] ^ best[None]) == differ)
    votes = decisive.sum(axis=1)
    left_out = (votes == 0) | (consistent.sum(axis=1) < 0.5 * votes)
    turned = best & ~left_out
    if 2 * turned.sum() > (~left_out).sum():  # keep most views as detected
        turned = ~best & ~left_out
    return turned, left_out


def settle_rig_half_turns(obs: Observations, board: Board, intrinsics: tuple) -> tuple[HalfTurns, tuple]:
    """The corner orders of a half-turn-symmetric board made to agree across a rig's cameras.

    Parameters
    ----------
    obs : Observations
        Corners (C, S, P, 2) and close-ups, as the intrinsics step saw them.
    board : Board
    intrinsics : tuple of IntrinsicsResult
        Per camera; their per-view poses (close-ups first, then sets) are turned to match.

    Returns
    -------
    (HalfTurns, tuple of IntrinsicsResult)
        `settle_half_turns` on every usable view posed with its camera's intrinsics, and the intrinsics
        with the turned views' poses turned and the left-out views' poses NaN.
    """
    offsets = [len(obs.closeups.get(name, ())) for name in obs.cameras]
    if not board.is_ambiguous:
        return settle_half_turns(obs.corners, board, None, None), intrinsics
    # every usable view posed, those the intrinsics step rejected too: an unposed view would keep its order
    poses = [estimate_board_poses(obs.corners[c], board, r.K, r.dist, r.model) for c, r in enumerate(intrinsics)]
    turns = settle_half_turns(obs.corners, board, np.stack([p[0] for p in poses]), np.stack([p[1] for p in poses]))
    if not turns.turned.any() and not turns.left_out.any():
        return turns, intrinsics
    out = []
    for c, (r, o) in enumerate(zip(intrinsics, offsets)):
        R, t = r.board_R.copy(), r.board_t.copy()
        flip = np.flatnonzero(turns.turned[c]) + o
        R[flip], t[flip] = turn_pose(R[flip], t[flip], board)
        gone = np.flatnonzero(turns.left_out[c]) + o
        R[gone], t[gone] = np.nan, np.nan
        out.append(replace(r, board_R=R, board_t=t))
    return turns, tuple(out)


def half_turn_metrics(board: Board, turns: HalfTurns, names) -> dict:
    """``{"half_turns": {turned_views, left_out, unsettled_pairs}}`` for the metrics; empty for other boards."""
    if not board.is_ambiguous:
        return {}
    return {"half_turns": {
        "turned_views": int(turns.n_turned),
        "left_out": [{"camera": names[c], "set": int(s), "reason": why} for (c, s), why in sorted(turns.reasons.items())],
        "unsettled_pairs": [[names[a], names[b]] for a, b in turns.unsettled_pairs],
    }}


def half_turn_warnings(turns: HalfTurns, names) -> list[dict]:
    """``half_turn`` warnings: pairs geometry could not settle, and the views left out."""
    out = []
    for a, b in turns.unsettled_pairs:
        out.append({"camera": names[b], "kind": "half_turn", "message": (
            f"cameras {names[a]} and {names[b]}: the board looks the same after a half turn and their shared "
            "sets fit both corner orders (the board neither turned nor moved enough between them); their relative "
            "pose may be off by a half turn about the board: add views with the board tilted and moved, or use "
            "a board with one odd and one even number of inner corners")})
    if turns.left_out.any():
        n = int(turns.left_out.sum())
        cams = sorted({names[c] for c, _ in turns.reasons})
        out.append({"camera": cams[0] if len(cams) == 1 else None, "kind": "half_turn", "message": (
            f"{n} view(s) of {', '.join(cams)} left out: the board looks the same after a half turn and their corner "
            "order could not be settled by geometry (half_turns.left_out in the metrics names each)")})
    return out
