"""A clip's view-selection scores, for inspecting them frame by frame: probabilities per frame and camera
that were not fitted on the frame's own user, the selection at a threshold, and where it disagrees with
the labels.

The forest (`cellkit.core.people.view_selection`) scores the frames of users it never saw when the
users are split into folds: each fold's frames come from forests trained on the other folds. Scoring
the frames a forest was fitted on would show an optimistic, nearly perfect selection.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from cellkit.core.people.view_selection import (ViewModelError, ViewSelector, confidence_scores, ndcg,
                                                select_views, train_view_selector, view_features)

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class ViewScores:
    """Probabilities of a clip and its labels.

    Parameters
    ----------
    cameras : tuple of str
    proba : ndarray (F, C)
        Score of every camera in every frame (a probability for the forest).
    labelled : ndarray (F, C) bool
        The cameras the labels name for each frame (the zone map's set of the frame's zone); all False
        in unlabelled frames.
    has_label : ndarray (F,) bool
        Frames with a label.
    source : str
        Where ``proba`` comes from, in words (e.g. ``"forest, held out by user (3 folds, 100 trees)"``).
    """

    cameras: tuple[str, ...]
    proba: np.ndarray
    labelled: np.ndarray
    has_label: np.ndarray
    source: str = ""

    def selected(self, threshold: float = 0.5, top_k: int | None = None) -> np.ndarray:
        """Cameras selected per frame, (F, C) bool (`select_views`)."""
        return select_views(self.proba, threshold, top_k)

    def disagreements(self, threshold: float = 0.5, top_k: int | None = None) -> np.ndarray:
        """Labelled frames whose selection differs from the labels, (F,) bool."""
        return frame_disagreements(self.selected(threshold, top_k), self.labelled, self.has_label)

    def ndcg(self) -> np.ndarray:
        """nDCG of each frame's ranking against its labels, (F,); NaN in unlabelled frames."""
        if not self.has_label.any():
            return np.full(len(self.proba), np.nan)
        return np.where(self.has_label, ndcg(self.proba, self.labelled), np.nan)


def frame_disagreements(selected: np.ndarray, labelled: np.ndarray, has_label: np.ndarray | None = None) -> np.ndarray:
    """Frames where the selected cameras are not exactly the labelled ones.

    Parameters
    ----------
    selected, labelled : ndarray (F, C) bool
    has_label : ndarray (F,) bool, optional
        Unlabelled frames never disagree (default: every frame is labelled).

    Returns
    -------
    ndarray (F,) bool
    """
    selected, labelled = np.asarray(selected, dtype=bool), np.asarray(labelled, dtype=bool)
    if selected.shape != labelled.shape:
        raise ValueError(f"selected {selected.shape} and labelled {labelled.shape} differ in shape")
    differ = (selected != labelled).any(axis=1)
    return differ if has_label is None else differ & np.asarray(has_label, dtype=bool)


def user_folds(groups: Sequence, n_folds: int | None) -> np.ndarray:
    """Fold of every frame, (F,) int: users dealt round-robin, in order of appearance, into ``n_folds``
    folds (None or more folds than users: one fold per user, i.e. leave one user out)."""
    groups = np.asarray(groups).astype(str)
    users = list(dict.fromkeys(groups))
    k = len(users) if n_folds is None else min(int(n_folds), len(users))
    if k < 2:
        raise ViewModelError("held-out scores need at least two users in two folds "
                             f"(users: {', '.join(users) or 'none'})")
    fold_of = {u: i % k for i, u in enumerate(users)}
    return np.array([fold_of[g] for g in groups], dtype=int)


def held_out_proba(features: np.ndarray, labels: np.ndarray, groups: Sequence, cameras: Sequence[str],
                   n_folds: int | None = 3, n_estimators: int = 100, seed: int = 0,
                   progress: Progress | None = None) -> np.ndarray:
    """Probability per frame and camera from forests that never saw the frame's user.

    Parameters
    ----------
    features : ndarray (F, C * 56)
        `view_features` of labelled frames.
    labels : ndarray (F, C) bool
    groups : sequence (F,)
        The user of every frame.
    n_folds : int or None
        Users split into this many folds (`user_folds`); None = leave one user out.
    progress : callable (done, total), optional
        Called after every camera forest of every fold.

    Returns
    -------
    ndarray (F, C)
    """
    fold = user_folds(groups, n_folds)
    k, C = int(fold.max()) + 1, len(cameras)
    proba = np.zeros((len(fold), C))
    for i in range(k):
        test = fold == i

        def step(done: int, total: int, i: int = i) -> None:
            if progress is not None:
                progress(i * C + done, k * C)

        model = train_view_selector(features[~test], labels[~test], list(cameras), n_estimators, seed=seed,
                                    progress=step)
        proba[test] = model.predict_proba(features[test])
    return proba


def model_proba(model: ViewSelector, keypoints: np.ndarray, cameras: Sequence[str]) -> np.ndarray:
    """A saved model's probabilities (F, C) for keypoints (C, F, 18, 3) of ``cameras`` (any order).

    Raises
    ------
    ViewModelError
        A camera the model was trained on has no keypoints (the message names the cameras).
    """
    cameras = list(cameras)
    missing = [c for c in model.cameras if c not in cameras]
    if missing:
        raise ViewModelError(f"the model was trained on cameras {', '.join(model.cameras)}; "
                             f"{', '.join(missing)} not in the keypoints ({', '.join(cameras)})")
    order = [cameras.index(c) for c in model.cameras]
    proba = np.zeros((keypoints.shape[1], len(cameras)))
    proba[:, order] = model.predict_proba(view_features(keypoints[order]))
    return proba


def score_views(keypoints: np.ndarray, cameras: Sequence[str], labelled: np.ndarray | None = None,
                has_label: np.ndarray | None = None, groups: Sequence | None = None,
                model: ViewSelector | None = None, n_folds: int | None = 3, n_estimators: int = 100, seed: int = 0,
                progress: Progress | None = None) -> ViewScores:
    """The scores to inspect: a saved model's, else held-out forests' (labels needed), else confidence.

    Parameters
    ----------
    keypoints : ndarray (C, F, 18, 3)
        The operator's OpenPose-18 skeletons.
    cameras : sequence of str (C)
    labelled : ndarray (F, C) bool, optional
        Labelled cameras (`zone_labels`); rows of unlabelled frames are ignored.
    has_label : ndarray (F,) bool, optional
        Frames with a label (default: every frame when ``labelled`` is given).
    groups : sequence (F,), optional
        User of every frame (entries of unlabelled frames are ignored).
    model : ViewSelector, optional
        Used as it is when given (no training).
    n_folds : int or None
        Folds of users for the held-out forests (None = leave one user out; 0 = one forest trained on
        every labelled frame, which scores its own training frames: optimistic).
    progress : callable (done, total), optional

    Returns
    -------
    ViewScores
        Without a model and without labels (or with a single user and ``n_folds`` > 0), the training-free
        `confidence_scores`.
    """
    cameras = tuple(cameras)
    C, F = keypoints.shape[:2]
    if labelled is None:
        labelled, has_label = np.zeros((F, C), dtype=bool), np.zeros(F, dtype=bool)
    has_label = np.ones(F, dtype=bool) if has_label is None else np.asarray(has_label, dtype=bool)
    labelled = np.asarray(labelled, dtype=bool) & has_label[:, None]
    if model is not None:
        trees = model.params.get("n_estimators", "?")
        return ViewScores(cameras, model_proba(model, keypoints, cameras), labelled, has_label,
                          f"saved model ({len(model.forests)} forests of {trees} trees)")
    users = np.asarray(groups if groups is not None else ["?"] * F).astype(str)
    n_users = len(set(users[has_label]))
    if not has_label.any() or (n_folds != 0 and n_users < 2):
        why = "no labels" if not has_label.any() else "a single user: nothing to hold out"
        return ViewScores(cameras, confidence_scores(keypoints), labelled, has_label,
                          f"confidence score (mean confidence x visible share; {why})")
    X = view_features(keypoints)
    proba = np.zeros((F, C))
    if n_folds == 0:
        model = train_view_selector(X[has_label], labelled[has_label], list(cameras), n_estimators, seed=seed,
                                    progress=progress)
        proba = model.predict_proba(X)
        source = f"forest trained on every labelled frame ({n_estimators} trees; optimistic)"
    else:
        proba[has_label] = held_out_proba(X[has_label], labelled[has_label], users[has_label], cameras, n_folds,
                                          n_estimators, seed, progress)
        k = n_users if n_folds is None else min(n_folds, n_users)
        source = f"forest, held out by user ({k} folds, {n_estimators} trees)"
        if not has_label.all():  # unlabelled frames: one forest on every labelled frame scores them
            model = train_view_selector(X[has_label], labelled[has_label], list(cameras), n_estimators, seed=seed)
            proba[~has_label] = model.predict_proba(X[~has_label])
    return ViewScores(cameras, proba, labelled, has_label, source)
