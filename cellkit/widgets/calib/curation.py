"""Bulk curation worked out before it is applied: what an action changes, which cameras it would cut off
the camera-pair graph, how to apply it keeping the graph connected, and how to take it back.

Pure functions on `Observations` and `Decisions` snapshots (no panel); `BulkCurator` shows them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from cellkit.core.calib.observations import Observations
from cellkit.core.calib.pairs import shared_views
from cellkit.io.calib.store import Decisions, edge

MIN_SHARED = 3  # shared sets a camera pair needs to be an edge (the pipeline's rule)


@dataclass(frozen=True)
class BulkPlan:
    """One bulk action, worked out on a snapshot of the decisions.

    Parameters
    ----------
    title : str
        The action in words ("Keep best 3 per cell").
    before, after : Decisions
        The snapshot it was planned on, and that snapshot with the action applied.
    rejected : tuple of (str, int)
        (camera, set) views the action rejects that were not rejected before.
    kept : tuple of (str, int)
        Views it marks as kept.
    cut_off : tuple of str
        Cameras that share an enabled pair with the reference camera's group before and not after.
    thinned : tuple of (str, str, int, int)
        Pairs (a, b, shared sets before, after) that fall below the edge rule and join a cut-off camera.
    note : str
        Why the action changes nothing, when it does not.
    """

    title: str
    before: Decisions
    after: Decisions
    rejected: tuple = ()
    kept: tuple = ()
    cut_off: tuple = ()
    thinned: tuple = ()
    note: str = ""

    @property
    def empty(self) -> bool:
        """True when applying the plan changes no decision."""
        return not self.rejected and not self.kept


def usable(observations: Observations, decisions: Decisions) -> np.ndarray:
    """(C, S) bool: views with a detected board that no decision rejected."""
    return decisions.apply(observations).seen


def graph_groups(observations: Observations, decisions: Decisions, min_shared: int = MIN_SHARED) -> list[list[str]]:
    """Cameras of each connected group of the enabled pair graph, largest first (camera order inside).

    A pair is an edge when both cameras saw at least ``min_shared`` sets that no decision rejected and the
    pair is not disabled: the rule `cellkit.core.calib.pairs.pair_graph` chains poses along.
    """
    names = list(observations.cameras)
    shared = shared_views(usable(observations, decisions))
    root = {n: n for n in names}

    def find(n: str) -> str:
        while root[n] != n:
            n = root[n] = root[root[n]]
        return n

    for i, a in enumerate(names):
        for j in range(i + 1, len(names)):
            b = names[j]
            if shared[i, j] >= min_shared and edge(a, b) not in decisions.disabled_edges:
                root[find(a)] = find(b)
    groups: dict = {}
    for n in names:
        groups.setdefault(find(n), []).append(n)
    return sorted(groups.values(), key=len, reverse=True)


def reference_of(observations: Observations, decisions: Decisions, reference: str | None = None) -> str:
    """The world camera: the pinned one, else ``reference``, else the first camera."""
    for name in (decisions.reference, reference):
        if name in observations.cameras:
            return name
    return observations.cameras[0]


def cut_off(observations: Observations, before: Decisions, after: Decisions, reference: str | None = None,
            min_shared: int = MIN_SHARED) -> tuple[str, ...]:
    """Cameras in the reference camera's group of the pair graph under ``before`` and not under ``after``."""
    ref = reference_of(observations, after, reference)

    def group(d: Decisions) -> set:
        return next(set(g) for g in graph_groups(observations, d, min_shared) if ref in g)

    lost = group(before) - group(after)
    return tuple(n for n in observations.cameras if n in lost)


def _thinned(observations, before, after, cut, min_shared) -> tuple:
    names = list(observations.cameras)
    s0, s1 = shared_views(usable(observations, before)), shared_views(usable(observations, after))
    out = []
    for i, a in enumerate(names):
        for j in range(i + 1, len(names)):
            b = names[j]
            if (a in cut) != (b in cut) and s0[i, j] >= min_shared > s1[i, j] and edge(a, b) not in after.disabled_edges:
                out.append((a, b, int(s0[i, j]), int(s1[i, j])))
    return tuple(out)


def _plan(observations, title, before, after, rejected, kept, reference, min_shared, note="") -> BulkPlan:
    cut = cut_off(observations, before, after, reference, min_shared)
    return BulkPlan(title, before, after, tuple(rejected), tuple(kept), cut,
                    _thinned(observations, before, after, set(cut), min_shared), note)


def _sharpness(quality: dict, key) -> float:
    return float(getattr(quality.get(key), "sharpness", np.nan))


def plan_reject_blurry(observations: Observations, quality: dict, decisions: Decisions, fraction: float = 0.5,
                       reference: str | None = None, min_shared: int = MIN_SHARED) -> BulkPlan:
    """Reject every usable view whose sharpness is below ``fraction`` of its camera's median sharpness.

    Sharpness (`cellkit.core.calib.detection.quality.ViewQuality`) is the variance of the Laplacian inside the
    board: its scale depends on the scene and the resolution, so the limit is relative to each camera's views.
    """
    ok = usable(observations, decisions)
    title = f"Reject all blurry (sharpness under {fraction:.0%} of the camera's median)"
    d, rejected, ratios = decisions, [], []
    for c, cam in enumerate(observations.cameras):
        sets = [int(s) for s in np.flatnonzero(ok[c]) if np.isfinite(_sharpness(quality, (cam, int(s))))]
        if not sets:
            continue
        values = np.array([_sharpness(quality, (cam, s)) for s in sets])
        median = float(np.median(values))
        if median <= 0:
            continue
        ratios.append(float(values.min()) / median)
        for s, v in zip(sets, values):
            if v < fraction * median:
                rejected.append((cam, s))
                d = d.with_view(cam, s, kept=False, reason=f"blurry (sharpness {v:.0f}, under {fraction:.0%} of "
                                                          f"{cam}'s median {median:.0f})")
    note = "" if rejected else (
        "No usable view has sharpness figures." if not ratios else
        f"No view is blurry by this rule: every camera's least sharp view has {min(ratios):.0%} of its median "
        f"sharpness (the limit is {fraction:.0%}).")
    return _plan(observations, title, decisions, d, rejected, (), reference, min_shared, note)


def plan_keep_best(observations: Observations, quality: dict, decisions: Decisions, n: int = 3,
                   reference: str | None = None, min_shared: int = MIN_SHARED) -> BulkPlan:
    """Per camera and coverage cell (where the board's centre fell on a 3 x 3 grid), mark the ``n`` sharpest
    usable views kept and reject the others; views already rejected stay as they are."""
    ok = usable(observations, decisions)
    groups: dict = {}
    for c, cam in enumerate(observations.cameras):
        for s in np.flatnonzero(ok[c]):
            q = quality.get((cam, int(s)))
            cell = tuple(np.ravel(getattr(q, "coverage_cell", ())).tolist())
            groups.setdefault((cam, cell), []).append((-np.nan_to_num(_sharpness(quality, (cam, int(s)))), int(s)))
    d, rejected, kept = decisions, [], []
    for (cam, _), items in sorted(groups.items(), key=lambda kv: str(kv[0])):
        for rank, (_, s) in enumerate(sorted(items)):
            if rank < n:
                if (cam, s) not in decisions.kept_views:
                    kept.append((cam, s))
                    d = d.with_view(cam, s, kept=True)
            else:
                rejected.append((cam, s))
                d = d.with_view(cam, s, kept=False, reason=f"not among the best {n} in its cell")
    note = "" if rejected or kept else f"Every cell of every camera has at most {n} usable views: nothing to reject."
    return _plan(observations, f"Keep best {n} per cell", decisions, d, rejected, kept, reference, min_shared, note)


def keep_connected(observations: Observations, quality: dict, plan: BulkPlan, reference: str | None = None,
                   min_shared: int = MIN_SHARED) -> BulkPlan:
    """``plan`` without the rejections that cut cameras off: for each cut-off camera, the pair to the
    reference's group that shared most sets keeps its sharpest shared sets until it is an edge again."""
    before, after = plan.before, plan.after
    rejected = set(plan.rejected)
    names = list(observations.cameras)
    for _ in names:
        cut = cut_off(observations, before, after, reference, min_shared)
        if not cut:
            break
        ok0, ok1 = usable(observations, before), usable(observations, after)
        s0, s1 = shared_views(ok0), shared_views(ok1)
        ref = reference_of(observations, after, reference)
        inside = next(g for g in graph_groups(observations, after, min_shared) if ref in g)
        links = [(int(s0[names.index(a), names.index(b)]), a, b) for a in inside for b in cut
                 if edge(a, b) not in after.disabled_edges and s0[names.index(a), names.index(b)] >= min_shared]
        if not links:
            break
        _, a, b = max(links)
        i, j = names.index(a), names.index(b)
        sets = [s for s in np.flatnonzero(ok0[i] & ok0[j] & ~(ok1[i] & ok1[j]))]
        sets.sort(key=lambda s: -np.nan_to_num(_sharpness(quality, (a, s)) + _sharpness(quality, (b, s))))
        for s in sets[:max(min_shared - int(s1[i, j]), 0)]:
            for key in ((a, int(s)), (b, int(s))):
                if key in rejected:
                    after = _with_state(after, key, _state(before, key))
                    rejected.discard(key)
    kept = tuple(k for k in plan.kept if _state(after, k) == _state(plan.after, k))
    title = plan.title + ", keeping the pair graph connected"
    return _plan(observations, title, before, after, [k for k in plan.rejected if k in rejected], kept,
                 reference, min_shared)


# ---- applying and taking back, leaving other edits alone ----
def _state(d: Decisions, key) -> tuple:
    if key in d.rejected_views:
        return ("rejected", d.rejected_views[key])
    return ("kept", "") if key in d.kept_views else ("", "")


def _with_state(d: Decisions, key, state: tuple) -> Decisions:
    rejected = {k: v for k, v in d.rejected_views.items() if k != key}
    kept = d.kept_views - {key}
    if state[0] == "rejected":
        rejected[key] = state[1]
    elif state[0] == "kept":
        kept = kept | {key}
    return replace(d, rejected_views=rejected, kept_views=kept)


def _move(current: Decisions, old: Decisions, new: Decisions) -> Decisions:
    """``current`` with every view that differs between ``old`` and ``new`` set as in ``new``, where
    ``current`` still holds it as in ``old`` (a view edited since, here or in another tab, is left alone)."""
    keys = set(old.rejected_views) | set(new.rejected_views) | old.kept_views | new.kept_views
    out = current
    for key in sorted(keys):
        if _state(old, key) != _state(new, key) and _state(current, key) == _state(old, key):
            out = _with_state(out, key, _state(new, key))
    return out


def apply_plan(current: Decisions, plan: BulkPlan) -> Decisions:
    """The decisions with ``plan`` applied to the views it changes (``current`` may be newer than the plan)."""
    return _move(current, plan.before, plan.after)


def revert_plan(current: Decisions, plan: BulkPlan) -> Decisions:
    """The decisions with an applied ``plan`` taken back: its views return to their state before it, except
    those edited since."""
    return _move(current, plan.after, plan.before)


def describe(plan: BulkPlan, min_shared: int = MIN_SHARED) -> str:
    """The plan in words for the page (Markdown)."""
    if plan.empty:
        return f"**{plan.title}**: nothing to do. {plan.note}"
    text = f"**{plan.title}**: rejects **{len(plan.rejected)}** view{'s' * (len(plan.rejected) != 1)}"
    if plan.kept:
        text += f" and marks {len(plan.kept)} kept"
    text += "."
    if plan.cut_off:
        them = "it" if len(plan.cut_off) == 1 else "them"
        pairs = ", ".join(f"{a}–{b} {n1} of {n0}" for a, b, n0, n1 in plan.thinned)
        text += (f"\n\n⚠ **This cuts the camera-pair graph**: {', '.join(plan.cut_off)} would share no pair with the "
                 f"reference camera's group, so the calibration could not place {them}"
                 + (f" (shared sets left: {pairs}; an edge needs {min_shared})." if pairs else "."))
    return text
