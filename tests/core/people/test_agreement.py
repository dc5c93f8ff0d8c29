"""Annotator agreement against textbook values (Cohen 1960 as on Wikipedia, Fleiss 1971's worked example)."""

from __future__ import annotations

import numpy as np
import pytest

from cellkit.core.people.labeling.agreement import (agreement, category_kappas, cohen_kappa, confusion_matrix,
                                                    consensus, fleiss_kappa, rating_counts, specific_agreement)

# Wikipedia, "Fleiss' kappa", worked example: 10 subjects, 14 raters each, 5 categories.
FLEISS_TABLE = np.array([
    [0, 0, 0, 0, 14], [0, 2, 6, 4, 2], [0, 0, 3, 5, 6], [0, 3, 9, 2, 0], [2, 2, 8, 1, 1],
    [7, 7, 0, 0, 0], [3, 2, 6, 3, 0], [2, 5, 3, 2, 2], [6, 5, 2, 1, 0], [0, 2, 2, 3, 7]])


def _pairs(yes_yes, yes_no, no_yes, no_no):
    """Two raters' ratings (0 = yes, 1 = no) with the given 2 x 2 cell counts."""
    a = [0] * yes_yes + [0] * yes_no + [1] * no_yes + [1] * no_no
    b = [0] * yes_yes + [1] * yes_no + [0] * no_yes + [1] * no_no
    return np.array(a), np.array(b)


@pytest.mark.parametrize("cells, kappa", [((20, 5, 10, 15), 0.4),           # p_o 0.7, p_e 0.5
                                          ((45, 15, 25, 15), 0.1304),       # same p_o 0.6 ...
                                          ((25, 35, 5, 35), 0.2593)])       # ... different kappa
def test_cohen_kappa_matches_the_textbook_examples(cells, kappa):
    a, b = _pairs(*cells)
    m = confusion_matrix(a, b, 2)
    assert m.tolist() == [[cells[0], cells[1]], [cells[2], cells[3]]]
    assert cohen_kappa(m) == pytest.approx(kappa, abs=5e-5)


def test_cohen_kappa_on_four_categories_matches_the_definition_counted_by_hand():
    rng = np.random.default_rng(3)
    a = rng.integers(0, 4, 200)
    b = np.where(rng.random(200) < 0.6, a, rng.integers(0, 4, 200))
    p_o = sum(x == y for x, y in zip(a, b)) / 200
    p_e = sum((list(a).count(k) / 200) * (list(b).count(k) / 200) for k in range(4))
    assert cohen_kappa(confusion_matrix(a, b, 4)) == pytest.approx((p_o - p_e) / (1 - p_e))


def test_cohen_kappa_edge_cases():
    assert cohen_kappa(np.array([[5, 0], [0, 5]])) == 1.0
    assert np.isnan(cohen_kappa(np.zeros((3, 3))))          # nothing rated by both
    assert np.isnan(cohen_kappa(np.array([[4, 0], [0, 0]])))  # one category only: chance agreement 1
    assert cohen_kappa(np.array([[0, 5], [5, 0]])) == -1.0


def test_confusion_matrix_skips_items_one_rater_left_out():
    m = confusion_matrix(np.array([0, 1, -1, 2]), np.array([0, 2, 1, -1]), 3)
    assert m.tolist() == [[1, 0, 0], [0, 0, 1], [0, 0, 0]]
    with pytest.raises(ValueError):
        confusion_matrix(np.array([0, 3]), np.array([0, 0]), 3)


def test_fleiss_kappa_matches_the_worked_example():
    assert fleiss_kappa(FLEISS_TABLE) == pytest.approx(0.210, abs=5e-4)
    # P_e and P-bar of the example: 0.213 and 0.378
    p_j = FLEISS_TABLE.sum(0) / FLEISS_TABLE.sum()
    assert p_j == pytest.approx([0.143, 0.200, 0.279, 0.150, 0.229], abs=5e-4)


def test_category_kappas_weigh_up_to_the_overall_kappa():
    per = category_kappas(FLEISS_TABLE)
    p = FLEISS_TABLE.sum(0) / FLEISS_TABLE.sum()
    w = p * (1 - p)
    assert (w @ per) / w.sum() == pytest.approx(fleiss_kappa(FLEISS_TABLE))
    two = rating_counts(np.array([[0, 0, 1], [1, 1, 1], [0, 1, 1], [0, 0, 0]]), 2)
    assert category_kappas(two) == pytest.approx([fleiss_kappa(two)] * 2)  # two categories: both the same


def test_fleiss_with_two_raters_is_scotts_pi():
    a, b = _pairs(20, 5, 10, 15)
    counts = rating_counts(np.stack([a, b], axis=1), 2)
    # pooled marginals 0.55 / 0.45: p_e = 0.505, pi = (0.7 - 0.505) / 0.495
    assert fleiss_kappa(counts) == pytest.approx((0.7 - 0.505) / 0.495)


def test_items_rated_once_are_left_out_and_unequal_rater_counts_work():
    ratings = np.array([[0, 0, -1], [1, 1, 1], [0, -1, -1], [2, 2, 0]])
    counts = rating_counts(ratings, 3)
    assert counts.tolist() == [[2, 0, 0], [0, 3, 0], [1, 0, 0], [1, 0, 2]]
    # by hand: P_i = 1, 1, 1/3 over items 0, 1, 3; p = (3, 3, 2) / 8
    p_bar = (1 + 1 + 1 / 3) / 3
    p_e = (9 + 9 + 4) / 64
    assert fleiss_kappa(counts) == pytest.approx((p_bar - p_e) / (1 - p_e))
    assert np.isnan(fleiss_kappa(rating_counts(np.array([[0, -1], [1, -1]]), 2)))


def test_specific_agreement_for_two_raters_is_the_dice_share():
    a, b = _pairs(20, 5, 10, 15)
    spec = specific_agreement(rating_counts(np.stack([a, b], axis=1), 2))
    assert spec == pytest.approx([2 * 20 / (25 + 30), 2 * 15 / (20 + 25)])


def test_agreement_picks_cohen_for_two_raters_and_fleiss_for_more():
    a, b = _pairs(20, 5, 10, 15)
    two = agreement(np.stack([a, b], axis=1), 2)
    assert two.method == "cohen" and two.kappa == pytest.approx(0.4) and two.n_items == 50
    assert two.observed == pytest.approx(0.7)
    # with two categories "zone 0 or not" is the whole question: both per-zone kappas equal the overall one
    assert two.category_kappa == pytest.approx([0.4, 0.4])
    many = agreement(np.array([[0, 0, 0], [1, 1, 0], [2, 2, 2], [0, -1, 0]]), 3)
    assert many.method == "fleiss" and many.n_items == 4
    assert many.kappa == pytest.approx(fleiss_kappa(rating_counts(np.array([[0, 0, 0], [1, 1, 0], [2, 2, 2],
                                                                            [0, -1, 0]]), 3)))
    assert agreement(np.array([[0], [1]]), 2).method == "none"


def test_consensus_is_the_majority_and_ties_are_left_out():
    ratings = np.array([[0, 0, 1], [1, 2, -1], [-1, -1, -1], [2, -1, -1]])
    assert consensus(ratings, 3).tolist() == [0, -1, -1, 2]


def test_inputs_are_not_changed():
    ratings = np.array([[0, 1], [1, 1]])
    before = ratings.copy()
    agreement(ratings, 2)
    consensus(ratings, 2)
    assert (ratings == before).all()
