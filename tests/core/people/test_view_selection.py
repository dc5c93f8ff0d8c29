import numpy as np
import pytest

from cellkit.core.synth.people import synthesize_people
from cellkit.core.people.view_selection import (ViewModelError, confidence_scores, evaluate_views, feature_names, ndcg, select_views,
                                         selection_scores, train_view_selector, view_features, zone_labels)


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=2, n_users=5, frames_per_zone=16)


def test_features_are_the_seed_54_plus_confidence_and_visible_count():
    kp = np.full((2, 1, 18, 3), np.nan)
    kp[..., 2] = 0
    kp[0, 0, :4] = [[10, 20, 0.5], [30, 40, 0.05], [50, 60, 1.0], [1, 2, 0.3]]
    X = view_features(kp)
    assert X.shape == (1, 112)
    np.testing.assert_allclose(X[0, :6], [10, 20, 0.5, 30, 40, 0.05])
    assert X[0, 12] == 0 and X[0, 54] == pytest.approx(1.85 / 18) and X[0, 55] == 3   # missing -> 0
    assert (X[0, 56:] == 0).all()
    names = feature_names(["a", "b"])
    assert names[0] == "a:nose.x" and names[55] == "a:n_visible" and names[56] == "b:nose.x"
    with pytest.raises(ViewModelError, match="18, 3"):
        view_features(np.zeros((2, 1, 17, 3)))


def test_zone_labels_follow_the_map():
    labels = zone_labels(["1", "2"], {"1": ["c2"], "2": ["c1", "c3"]}, ["c1", "c2", "c3"])
    np.testing.assert_array_equal(labels, [[0, 1, 0], [1, 0, 1]])
    with pytest.raises(ViewModelError, match="zone\\(s\\) 5 not in the zone map"):
        zone_labels(["5"], {"1": ["c1"]}, ["c1"])
    with pytest.raises(ViewModelError, match="camera\\(s\\) c9"):
        zone_labels(["1"], {"1": ["c9"]}, ["c1"])


def test_ndcg_and_scores_by_hand():
    proba = np.array([[0.9, 0.2, 0.6], [0.1, 0.8, 0.7]])
    labels = np.array([[1, 0, 1], [1, 0, 0]], dtype=bool)
    # frame 2: the relevant camera is ranked third -> DCG 1/log2(4) = 0.5, IDCG 1
    np.testing.assert_allclose(ndcg(proba, labels), [1.0, 0.5])
    s = selection_scores(proba, labels)
    assert s["precision"] == pytest.approx(2 / 4) and s["recall"] == pytest.approx(2 / 3)
    assert s["accuracy"] == pytest.approx(3 / 6) and s["ndcg"] == pytest.approx(0.75)
    np.testing.assert_array_equal(select_views(proba, 0.5, top_k=1), [[1, 0, 0], [0, 1, 0]])


def test_packed_forest_matches_scikit_learn(cell):
    X, Y = view_features(cell.keypoints), cell.labels()
    model = train_view_selector(X[:200], Y[:200], cell.names, n_estimators=15)
    expected = np.stack([f.predict_proba(X[200:])[:, list(f.classes_).index(True)] for f in model.forests], 1)
    np.testing.assert_allclose(model.predict_proba(X[200:]), expected, atol=1e-12)
    assert model.feature_importances().shape == (6 * 56,)


def test_fewer_cameras_than_trained_is_a_clear_error(cell):
    X, Y = view_features(cell.keypoints), cell.labels()
    model = train_view_selector(X, Y, cell.names, n_estimators=5)
    with pytest.raises(ViewModelError, match="trained on 6 cameras.*5 cameras"):
        model.predict_proba(view_features(cell.keypoints[:5]))


def test_leave_one_user_out_generalises(cell):
    X, Y = view_features(cell.keypoints), cell.labels()
    ev = evaluate_views(X, Y, cell.users, cell.names, "users", n_estimators=20)
    assert [r["fold"] for r in ev.rows] == [f"user{i}" for i in range(1, 6)]
    assert ev.mean["accuracy"] > 0.8 and ev.mean["recall"] > 0.75 and ev.mean["ndcg"] > 0.9
    kinds = ev.importance_by_kind()
    assert sum(kinds.values()) == pytest.approx(1.0)
    # a forest that sees shuffled labels cannot beat chance by much: the scores come from the poses
    shuffled = evaluate_views(X, Y[np.random.default_rng(0).permutation(len(Y))], cell.users, cell.names,
                              "users", n_estimators=20)
    assert shuffled.mean["accuracy"] < ev.mean["accuracy"] - 0.2


def test_split_fold(cell):
    X, Y = view_features(cell.keypoints), cell.labels()
    ev = evaluate_views(X, Y, cell.users, cell.names, "split", n_estimators=10)
    assert len(ev.rows) == 1 and ev.rows[0]["n_frames"] == 64


def test_confidence_ranking_without_training(cell):
    scores = confidence_scores(cell.keypoints)
    assert scores.shape == (len(cell.frames), 6)
    # the zone map's cameras are ranked first more often than chance (2-3 of 6 cameras are relevant)
    top = np.argmax(scores, axis=1)
    assert cell.labels()[np.arange(len(top)), top].mean() > 0.7
