"""Pose-guided view selection (seed Sections 4.3 and 5.3-5.4): which cameras see the operator best.

Per frame, every camera's OpenPose-18 skeleton (18 x 3 -> 54 values) plus its mean confidence and
visible-joint count are concatenated over the cameras. One random forest per camera (100 trees,
max_features sqrt, max_depth None), trained on randomly under-sampled data, gives the probability
that the camera belongs to the frame's best set; the 0.5 threshold (and an optional top-k) selects.
For speed the trained trees are also packed into flat arrays and evaluated with numpy.
"""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoints import normalise_missing

FEATURES_PER_CAMERA = 56
VISIBLE_CONFIDENCE = 0.1


class ViewModelError(CellkitError):
    """The view-selection model does not fit the data it is given (cameras, feature count)."""


def view_features(keypoints: np.ndarray) -> np.ndarray:
    """Feature matrix of synchronised skeletons.

    Parameters
    ----------
    keypoints : ndarray, shape (n_cameras, n_frames, 18, 3)
        OpenPose-18 x px, y px, confidence; missing joints (NaN or confidence 0) become (0, 0, 0)
        as in OpenPose files.

    Returns
    -------
    ndarray, shape (n_frames, n_cameras * 56)
        Per camera the 54 raw values, the mean confidence and the number of joints with confidence
        above 0.1, cameras in input order.
    """
    kp = normalise_missing(keypoints)
    if kp.ndim != 4 or kp.shape[2:] != (18, 3):
        raise ViewModelError(f"keypoints must be (n_cameras, n_frames, 18, 3), got {kp.shape}")
    kp = np.where(np.isfinite(kp), kp, 0.0)
    C, F = kp.shape[:2]
    raw = kp.reshape(C, F, 54)
    conf = kp[..., 2]
    derived = np.stack([conf.mean(-1), (conf > VISIBLE_CONFIDENCE).sum(-1).astype(np.float64)], axis=-1)
    return np.concatenate([raw, derived], axis=-1).transpose(1, 0, 2).reshape(F, C * FEATURES_PER_CAMERA)


def feature_names(cameras: list[str]) -> list[str]:
    """Names of the `view_features` columns, e.g. ``cam1:r_wrist.conf``, ``cam1:mean_conf``."""
    from cellkit.core.people.keypoints import OPENPOSE18

    per = [f"{j}.{v}" for j in OPENPOSE18.joints for v in ("x", "y", "conf")] + ["mean_conf", "n_visible"]
    return [f"{c}:{p}" for c in cameras for p in per]


def zone_labels(zones, zone_map: dict, cameras: list[str]) -> np.ndarray:
    """Binary targets (n_frames, n_cameras): camera is in the set the zone map gives the frame's zone."""
    unknown_cams = sorted({c for cams in zone_map.values() for c in cams} - set(cameras))
    if unknown_cams:
        raise ViewModelError(f"zone map names camera(s) {', '.join(unknown_cams)} not in the data ({', '.join(cameras)})")
    unknown_zones = sorted({str(z) for z in zones} - set(map(str, zone_map)))
    if unknown_zones:
        raise ViewModelError(f"zone(s) {', '.join(unknown_zones)} not in the zone map (zones: {', '.join(map(str, zone_map))})")
    zmap = {str(k): set(v) for k, v in zone_map.items()}
    return np.array([[c in zmap[str(z)] for c in cameras] for z in zones], dtype=bool)


@dataclass(frozen=True)
class PackedForest:
    """Trees of several forests in flat arrays (node ids are global), evaluated with numpy."""

    left: np.ndarray       # (n_nodes,) child index or -1 at leaves
    right: np.ndarray
    feature: np.ndarray
    threshold: np.ndarray
    positive: np.ndarray   # (n_nodes,) fraction of the positive class at the node
    roots: np.ndarray      # (n_trees,)
    output: np.ndarray     # (n_trees,) which output (camera) the tree votes for
    n_outputs: int

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Mean positive fraction over each output's trees, shape (n_samples, n_outputs)."""
        X = np.asarray(X, dtype=np.float32)
        nodes = np.broadcast_to(self.roots, (len(X), len(self.roots))).copy()
        rows = np.arange(len(X))[:, None]
        while True:
            inner = self.left[nodes] >= 0
            if not inner.any():
                break
            go_left = X[rows, self.feature[nodes]] <= self.threshold[nodes]
            nodes = np.where(inner, np.where(go_left, self.left[nodes], self.right[nodes]), nodes)
        votes = self.positive[nodes]
        out = np.zeros((len(X), self.n_outputs))
        np.add.at(out.T, self.output, votes.T)
        return out / np.bincount(self.output, minlength=self.n_outputs)


def pack_forests(forests: list) -> PackedForest:
    """Pack fitted scikit-learn classifiers (one per output, binary) into a `PackedForest`."""
    parts, offset = [], 0
    for out, forest in enumerate(forests):
        pos = list(forest.classes_).index(True) if True in list(forest.classes_) else None
        for est in forest.estimators_:
            tree = est.tree_
            value = tree.value[:, 0, :]
            frac = value[:, pos] / value.sum(axis=1) if pos is not None else np.zeros(tree.node_count)
            left = np.where(tree.children_left >= 0, tree.children_left + offset, -1)
            right = np.where(tree.children_right >= 0, tree.children_right + offset, -1)
            parts.append((left, right, tree.feature.clip(0), tree.threshold, frac, offset, out))
            offset += tree.node_count
    cat = [np.concatenate([p[i] for p in parts]) for i in range(5)]
    return PackedForest(cat[0].astype(np.int64), cat[1].astype(np.int64), cat[2].astype(np.int64),
                        cat[3].astype(np.float32), cat[4], np.array([p[5] for p in parts]),
                        np.array([p[6] for p in parts]), len(forests))


@dataclass(frozen=True)
class ViewSelector:
    """A trained view-selection model.

    Parameters
    ----------
    cameras : tuple of str
        Camera order of the features it was trained on.
    forests : tuple of RandomForestClassifier
        One per camera.
    packed : PackedForest
    params : dict
        Training settings (trees, seed, under-sampling).
    """

    cameras: tuple[str, ...]
    forests: tuple
    packed: PackedForest = field(repr=False)
    params: dict = field(default_factory=dict)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """Probability per frame and camera, shape (n_frames, n_cameras), from `view_features` rows."""
        features = np.atleast_2d(np.asarray(features, dtype=np.float64))
        expected = len(self.cameras) * FEATURES_PER_CAMERA
        if features.shape[1] != expected:
            raise ViewModelError(
                f"the model was trained on {len(self.cameras)} cameras ({', '.join(self.cameras)}, {expected} "
                f"features) but got {features.shape[1]} features ({features.shape[1] / FEATURES_PER_CAMERA:g} cameras)")
        return self.packed.predict_proba(features)

    def feature_importances(self) -> np.ndarray:
        """Mean impurity importance of every feature over the cameras' forests, shape (n_features,)."""
        return np.mean([f.feature_importances_ for f in self.forests], axis=0)


def train_view_selector(features: np.ndarray, labels: np.ndarray, cameras: list[str], n_estimators: int = 100,
                        under_sample: bool = True, seed: int = 0, progress=None) -> ViewSelector:
    """Fit one random forest per camera (seed hyper-parameters), each on randomly under-sampled data.

    Parameters
    ----------
    features : ndarray, shape (n_frames, n_cameras * 56)
    labels : ndarray, shape (n_frames, n_cameras), bool
    cameras : list of str
    progress : callable (done, total), optional
        Called after each camera's forest.
    """
    from imblearn.under_sampling import RandomUnderSampler
    from sklearn.ensemble import RandomForestClassifier

    features = np.asarray(features, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    if labels.shape != (len(features), len(cameras)) or features.shape[1] != len(cameras) * FEATURES_PER_CAMERA:
        raise ViewModelError(f"features {features.shape} and labels {labels.shape} do not fit {len(cameras)} cameras")
    forests = []
    for c in range(len(cameras)):
        X, y = features, labels[:, c]
        if under_sample and 0 < y.sum() < len(y):
            X, y = RandomUnderSampler(random_state=seed + c).fit_resample(X, y)
        forest = RandomForestClassifier(n_estimators=n_estimators, max_features="sqrt", max_depth=None,
                                        random_state=seed + c, n_jobs=1)
        forests.append(forest.fit(X, y))
        if progress is not None:
            progress(c + 1, len(cameras))
    params = {"n_estimators": n_estimators, "under_sample": under_sample, "seed": seed}
    return ViewSelector(tuple(cameras), tuple(forests), pack_forests(forests), params)


def confidence_scores(keypoints: np.ndarray) -> np.ndarray:
    """Training-free view score (n_frames, n_cameras): mean joint confidence x share of visible joints.

    The two quantities the seed found most important; ranks the cameras of any rig (e.g. Pose2Sim's four)
    without a trained model. ``keypoints`` (n_cameras, n_frames, n_joints, 3), any schema.
    """
    conf = normalise_missing(keypoints)[..., 2]
    return (conf.mean(-1) * (conf > VISIBLE_CONFIDENCE).mean(-1)).T


def select_views(proba: np.ndarray, threshold: float = 0.5, top_k: int | None = None) -> np.ndarray:
    """Cameras to use per frame (n_frames, n_cameras) bool: above ``threshold``, at most the ``top_k`` best."""
    proba = np.asarray(proba, dtype=np.float64)
    chosen = proba > threshold
    if top_k is not None:
        rank = np.argsort(np.argsort(-proba, axis=1, kind="stable"), axis=1)
        chosen &= rank < top_k
    return chosen


def ndcg(proba: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """nDCG of ranking the cameras by probability against binary relevance, per frame (n_frames,).

    DCG = sum_i rel_i / log2(i + 1) over the full ranking (i = 1 for the top camera); IDCG is the DCG of
    the ideal ranking. Frames with no relevant camera get 1 when nothing is ranked relevant (defined as 1).
    """
    proba, labels = np.asarray(proba), np.asarray(labels, dtype=np.float64)
    order = np.argsort(-proba, axis=1, kind="stable")
    discount = 1.0 / np.log2(np.arange(2, proba.shape[1] + 2))
    dcg = (np.take_along_axis(labels, order, axis=1) * discount).sum(1)
    idcg = (-np.sort(-labels, axis=1) * discount).sum(1)
    return np.where(idcg > 0, dcg / np.where(idcg > 0, idcg, 1.0), 1.0)


def selection_scores(proba: np.ndarray, labels: np.ndarray, threshold: float = 0.5,
                     top_k: int | None = None) -> dict:
    """Precision, recall, accuracy over all (frame, camera) decisions and mean nDCG (seed eq. 4.14-4.17)."""
    labels = np.asarray(labels, dtype=bool)
    chosen = select_views(proba, threshold, top_k)
    tp = float((chosen & labels).sum())
    fp = float((chosen & ~labels).sum())
    fn = float((~chosen & labels).sum())
    return {"precision": tp / (tp + fp) if tp + fp else float("nan"),
            "recall": tp / (tp + fn) if tp + fn else float("nan"),
            "accuracy": float((chosen == labels).mean()),
            "ndcg": float(ndcg(proba, labels).mean()),
            "n_frames": int(len(labels))}


def _fold(args):
    features, labels, cameras, train, test, n_estimators, seed, threshold, top_k = args
    model = train_view_selector(features[train], labels[train], cameras, n_estimators, seed=seed)
    proba = model.predict_proba(features[test])
    return selection_scores(proba, labels[test], threshold, top_k), model.feature_importances()


@dataclass(frozen=True)
class Evaluation:
    """Cross-validated view-selection scores.

    Parameters
    ----------
    rows : list of dict
        One per fold: ``fold`` (the held-out user, or "split"), precision, recall, accuracy, ndcg, n_frames.
    mean : dict
        The mean of each score over the folds.
    importances : ndarray (n_features,)
        Feature importances averaged over the folds' models.
    feature_names : list of str
    """

    rows: list
    mean: dict
    importances: np.ndarray
    feature_names: list

    def importance_by_kind(self) -> dict:
        """Total importance per feature kind (x, y, conf, mean_conf, n_visible), summed over cameras and joints."""
        kinds: dict = {}
        for name, value in zip(self.feature_names, self.importances):
            kind = name.split(":")[1].split(".")[-1]
            kinds[kind] = kinds.get(kind, 0.0) + float(value)
        return dict(sorted(kinds.items(), key=lambda kv: -kv[1]))


def evaluate_views(features: np.ndarray, labels: np.ndarray, groups, cameras: list[str], folds: str = "users",
                   n_estimators: int = 100, seed: int = 0, threshold: float = 0.5, top_k: int | None = None,
                   executor: Executor | None = None, progress=None) -> Evaluation:
    """Leave-one-user-out (``folds="users"``) or a seeded 80/20 split (``"split"``) evaluation.

    Parameters
    ----------
    features : ndarray (n_frames, n_cameras * 56)
    labels : ndarray (n_frames, n_cameras) bool
    groups : array (n_frames,)
        The user of every frame.
    executor : concurrent.futures.Executor, optional
        Runs the folds (e.g. a process pool or a dask client's executor); in-process when None.
    progress : callable (done, total), optional
        Called as the folds finish (in order).
    """
    groups = np.asarray(groups).astype(str)
    features, labels = np.asarray(features, dtype=np.float64), np.asarray(labels, dtype=bool)
    if folds == "users":
        users = list(dict.fromkeys(groups))
        if len(users) < 2:
            raise ViewModelError("leave-one-user-out needs at least two users")
        splits = [(u, groups != u, groups == u) for u in users]
    elif folds == "split":
        rng = np.random.default_rng(seed)
        test = np.zeros(len(groups), dtype=bool)
        test[rng.permutation(len(groups))[: max(1, round(0.2 * len(groups)))]] = True
        splits = [("split", ~test, test)]
    else:
        raise ValueError(f"folds must be 'users' or 'split', got {folds!r}")
    jobs = [(features, labels, list(cameras), tr, te, n_estimators, seed, threshold, top_k) for _, tr, te in splits]
    results = []
    for result in (executor.map(_fold, jobs) if executor is not None else map(_fold, jobs)):
        results.append(result)
        if progress is not None:
            progress(len(results), len(jobs))
    rows = [{"fold": name, **scores} for (name, _, _), (scores, _) in zip(splits, results)]
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("precision", "recall", "accuracy", "ndcg")}
    importances = np.mean([imp for _, imp in results], axis=0)
    return Evaluation(rows, mean, importances, feature_names(list(cameras)))
