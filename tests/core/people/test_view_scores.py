import numpy as np
import pytest

from cellkit.core.people.view_scores import (ViewScores, frame_disagreements, held_out_proba, score_views,
                                             user_folds)
from cellkit.core.people.view_selection import ViewModelError, train_view_selector, view_features
from cellkit.core.synth.people import synthesize_people


@pytest.fixture(scope="module")
def cell():
    return synthesize_people(seed=3, n_users=3, frames_per_zone=6)


def test_disagreements_by_hand():
    sel = np.array([[1, 0, 1], [1, 0, 0], [0, 1, 0]], dtype=bool)
    lab = np.array([[1, 0, 1], [1, 1, 0], [0, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(frame_disagreements(sel, lab), [False, True, True])
    np.testing.assert_array_equal(frame_disagreements(sel, lab, [True, True, False]), [False, True, False])
    scores = ViewScores(("a", "b", "c"), np.array([[0.9, 0.1, 0.6], [0.7, 0.15, 0.2], [0.2, 0.8, 0.1]]), lab,
                        np.array([True, True, False]))
    np.testing.assert_array_equal(scores.selected(0.5), sel)
    np.testing.assert_array_equal(scores.disagreements(0.5), [False, True, False])   # frame 2 has no label
    np.testing.assert_array_equal(scores.disagreements(0.5, top_k=1), [True, True, False])
    ndcg = scores.ndcg()  # frame 1 ranks a, c, b: (1 + 1 / log2 4) / (1 + 1 / log2 3)
    assert ndcg[0] == 1.0 and np.isnan(ndcg[2]) and ndcg[1] == pytest.approx(1.5 / (1 + 1 / np.log2(3)))


def test_user_folds_deal_users_round_robin():
    np.testing.assert_array_equal(user_folds(["u1", "u1", "u2", "u3", "u4"], 3), [0, 0, 1, 2, 0])
    np.testing.assert_array_equal(user_folds(["a", "b", "a"], None), [0, 1, 0])   # leave one user out
    with pytest.raises(ViewModelError, match="two users"):
        user_folds(["a", "a"], 3)


def test_held_out_probabilities_come_from_forests_that_never_saw_the_user(cell):
    X, Y, users = view_features(cell.keypoints), cell.labels(), cell.users
    steps = []
    proba = held_out_proba(X, Y, users, cell.names, n_folds=None, n_estimators=5,
                           progress=lambda done, total: steps.append((done, total)))
    assert steps[-1] == (18, 18) and len(steps) == 18          # 3 folds x 6 camera forests
    first = users == users[0]
    alone = train_view_selector(X[~first], Y[~first], cell.names, n_estimators=5)
    np.testing.assert_allclose(proba[first], alone.predict_proba(X[first]))


def test_score_views_picks_model_forest_or_confidence(cell):
    kp, Y = cell.keypoints, cell.labels()
    has = np.ones(len(Y), dtype=bool)
    held = score_views(kp, cell.names, Y, has, cell.users, n_folds=2, n_estimators=5)
    assert held.source.startswith("forest, held out by user (2 folds") and held.proba.shape == Y.shape
    model = train_view_selector(view_features(kp), Y, cell.names, n_estimators=5)
    saved = score_views(kp[::-1], cell.names[::-1], Y[:, ::-1], has, cell.users, model=model)  # any camera order
    np.testing.assert_allclose(saved.proba[:, ::-1], model.predict_proba(view_features(kp)))
    assert saved.source.startswith("saved model")
    plain = score_views(kp, cell.names)
    assert plain.source.startswith("confidence score") and not plain.has_label.any()
    with pytest.raises(ViewModelError, match="cam6 not in the keypoints"):
        score_views(kp[:5], cell.names[:5], model=model)
