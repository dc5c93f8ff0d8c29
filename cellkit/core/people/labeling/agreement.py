"""Agreement between annotators who labelled the same frames: Cohen's and Fleiss' kappa, per-category
agreement, confusion matrices and majority consensus.

Ratings are integer category indices ``0 .. K-1``; ``-1`` marks an item a rater did not label. Every
function is pure: arrays in, arrays (or floats) out, inputs never changed. An undefined statistic (no
item rated twice, or every rating in one category so chance agreement is 1) is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MISSING = -1


def confusion_matrix(a: np.ndarray, b: np.ndarray, n_categories: int) -> np.ndarray:
    """Counts of (rater a's category, rater b's category) over the items both rated.

    Parameters
    ----------
    a, b : ndarray, shape (N,), int
        Category of each item from each rater; ``-1`` = not rated (the item is left out).
    n_categories : int
        K.

    Returns
    -------
    ndarray, shape (K, K), int
        ``m[i, j]`` = items rater a put in category i and rater b in category j.
    """
    a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"ratings must be two (N,) arrays of the same length, got {a.shape} and {b.shape}")
    both = (a >= 0) & (b >= 0)
    if ((a >= n_categories) | (b >= n_categories)).any():
        raise ValueError(f"a category index is not below n_categories={n_categories}")
    out = np.zeros((n_categories, n_categories), dtype=np.int64)
    np.add.at(out, (a[both], b[both]), 1)
    return out


def cohen_kappa(confusion: np.ndarray) -> float:
    """Cohen's kappa of two raters from their confusion matrix.

    kappa = (p_o - p_e) / (1 - p_e), p_o the observed agreement (trace / total), p_e the agreement
    expected from each rater's own category frequencies.

    Parameters
    ----------
    confusion : ndarray, shape (K, K)
        As `confusion_matrix` returns.

    Returns
    -------
    float
        In [-1, 1]; NaN with no items or when p_e = 1 (both raters used one and the same category only).
    """
    m = np.asarray(confusion, dtype=np.float64)
    n = m.sum()
    if n == 0:
        return float("nan")
    p_o = np.trace(m) / n
    p_e = float((m.sum(axis=1) / n) @ (m.sum(axis=0) / n))
    return float("nan") if np.isclose(p_e, 1.0) else float((p_o - p_e) / (1.0 - p_e))


def rating_counts(ratings: np.ndarray, n_categories: int) -> np.ndarray:
    """Per item, how many raters chose each category.

    Parameters
    ----------
    ratings : ndarray, shape (N, R), int
        Item x rater categories, ``-1`` = not rated.
    n_categories : int

    Returns
    -------
    ndarray, shape (N, K), int
    """
    r = np.asarray(ratings, dtype=np.int64)
    if r.ndim != 2:
        raise ValueError(f"ratings must be (N, R), got shape {r.shape}")
    if (r >= n_categories).any():
        raise ValueError(f"a category index is not below n_categories={n_categories}")
    out = np.zeros((r.shape[0], n_categories), dtype=np.int64)
    rows, cols = np.nonzero(r >= 0)
    np.add.at(out, (rows, r[rows, cols]), 1)
    return out


def _usable(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    counts = np.asarray(counts, dtype=np.float64)
    n_i = counts.sum(axis=1)
    keep = n_i >= 2  # an item rated once says nothing about agreement
    return counts[keep], n_i[keep]


def fleiss_kappa(counts: np.ndarray) -> float:
    """Fleiss' kappa of many raters from per-item category counts.

    kappa = (P - P_e) / (1 - P_e) with P the mean over items of
    P_i = sum_j n_ij (n_ij - 1) / (n_i (n_i - 1)), and P_e = sum_j p_j^2, p_j = sum_i n_ij / sum_i n_i.
    With the same number of raters on every item this is Fleiss (1971); items may also have different
    numbers of raters (then p_j weighs items by their raters). Items rated fewer than twice are left out.

    Parameters
    ----------
    counts : ndarray, shape (N, K)
        As `rating_counts` returns.

    Returns
    -------
    float
        NaN when no item has two ratings or P_e = 1.
    """
    c, n_i = _usable(counts)
    if len(c) == 0:
        return float("nan")
    p_item = (c * (c - 1)).sum(axis=1) / (n_i * (n_i - 1))
    p_j = c.sum(axis=0) / n_i.sum()
    p_e = float(p_j @ p_j)
    return float("nan") if np.isclose(p_e, 1.0) else float((p_item.mean() - p_e) / (1.0 - p_e))


def category_kappas(counts: np.ndarray) -> np.ndarray:
    """Fleiss' kappa of each category against all the others.

    kappa_j = 1 - sum_i n_ij (n_i - n_ij) / (sum_i n_i (n_i - 1) p_j (1 - p_j)); the overall Fleiss
    kappa is the p_j (1 - p_j)-weighted mean of these (equal raters per item).

    Returns
    -------
    ndarray, shape (K,)
        NaN for a category nobody (or everybody, always) chose.
    """
    c, n_i = _usable(counts)
    k = np.asarray(counts).shape[1]
    if len(c) == 0:
        return np.full(k, np.nan)
    p_j = c.sum(axis=0) / n_i.sum()
    disagree = (c * (n_i[:, None] - c)).sum(axis=0)
    denom = (n_i * (n_i - 1)).sum() * p_j * (1.0 - p_j)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(denom > 0, 1.0 - disagree / np.where(denom > 0, denom, 1.0), np.nan)


def specific_agreement(counts: np.ndarray) -> np.ndarray:
    """Proportion of specific agreement per category: of the ratings in category j, the share another
    rater of the same item also put in j (for two raters 2 n_jj / (n_j. + n_.j)).

    Returns
    -------
    ndarray, shape (K,)
        In [0, 1]; NaN for a category never chosen on an item rated twice.
    """
    c, n_i = _usable(counts)
    k = np.asarray(counts).shape[1]
    if len(c) == 0:
        return np.full(k, np.nan)
    agree = (c * (c - 1)).sum(axis=0)
    possible = (c * (n_i[:, None] - 1)).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(possible > 0, agree / np.where(possible > 0, possible, 1.0), np.nan)


def consensus(ratings: np.ndarray, n_categories: int) -> np.ndarray:
    """The majority category of each item; ``-1`` for unrated items and ties.

    Parameters
    ----------
    ratings : ndarray, shape (N, R), int

    Returns
    -------
    ndarray, shape (N,), int
    """
    counts = rating_counts(ratings, n_categories)
    if counts.shape[1] == 0:
        return np.full(counts.shape[0], MISSING, dtype=np.int64)
    best = counts.argmax(axis=1)
    top = counts.max(axis=1)
    tie = (counts == top[:, None]).sum(axis=1) > 1
    return np.where((top > 0) & ~tie, best, MISSING).astype(np.int64)


@dataclass(frozen=True)
class Agreement:
    """Agreement of the raters over the items at least two of them rated.

    Parameters
    ----------
    method : str
        ``"cohen"`` (exactly two raters), ``"fleiss"`` (more), ``"none"`` (fewer than two raters).
    kappa : float
        Overall kappa; NaN when undefined.
    observed : float
        Share of agreeing rater pairs per item (for two raters: share of items agreed on).
    n_items : int
        Items rated at least twice (the ones the statistics use).
    category_kappa : ndarray, shape (K,)
        Per category: Cohen's kappa of "this category or not" for two raters, Fleiss' category kappa
        for more.
    category_agreement : ndarray, shape (K,)
        `specific_agreement` per category.
    """

    method: str
    kappa: float
    observed: float
    n_items: int
    category_kappa: np.ndarray
    category_agreement: np.ndarray


def agreement(ratings: np.ndarray, n_categories: int) -> Agreement:
    """Cohen's kappa for two raters, Fleiss' for more, with per-category figures.

    Parameters
    ----------
    ratings : ndarray, shape (N, R), int
        Item x rater categories, ``-1`` = not rated.
    n_categories : int

    Returns
    -------
    Agreement
    """
    r = np.asarray(ratings, dtype=np.int64).reshape(len(ratings), -1)
    k = int(n_categories)
    counts = rating_counts(r, k)
    usable = counts.sum(axis=1) >= 2
    c, n_i = _usable(counts)
    observed = float(((c * (c - 1)).sum(axis=1) / (n_i * (n_i - 1))).mean()) if len(c) else float("nan")
    nan = np.full(k, np.nan)
    if r.shape[1] < 2:
        return Agreement("none", float("nan"), float("nan"), 0, nan, nan)
    spec = specific_agreement(counts)
    if r.shape[1] == 2:
        m = confusion_matrix(r[:, 0], r[:, 1], k)
        per = np.array([cohen_kappa(_one_vs_rest(m, j)) for j in range(k)]) if k else nan
        return Agreement("cohen", cohen_kappa(m), observed, int(usable.sum()), per, spec)
    return Agreement("fleiss", fleiss_kappa(counts), observed, int(usable.sum()), category_kappas(counts), spec)


def _one_vs_rest(m: np.ndarray, j: int) -> np.ndarray:
    """The 2 x 2 confusion matrix of "category j or not" from a K x K one."""
    total = m.sum()
    both = m[j, j]
    a_only = m[j].sum() - both
    b_only = m[:, j].sum() - both
    return np.array([[both, a_only], [b_only, total - both - a_only - b_only]])


def ratings_table(labels: dict, categories: list[str]) -> tuple[list[int], list[str], np.ndarray]:
    """Arrange ``{(item, rater): category name}`` labels as an item x rater table.

    Parameters
    ----------
    labels : dict (int, str) -> str
    categories : list of str
        Category names in index order; labels naming another category count as not rated.

    Returns
    -------
    items : list of int
        Sorted.
    raters : list of str
        Sorted.
    ratings : ndarray, shape (N, R), int
        Category indices, ``-1`` = not rated.
    """
    index = {c: i for i, c in enumerate(categories)}
    items = sorted({int(i) for i, _ in labels})
    raters = sorted({r for _, r in labels})
    row, col = {f: n for n, f in enumerate(items)}, {r: n for n, r in enumerate(raters)}
    table = np.full((len(items), len(raters)), MISSING, dtype=np.int64)
    for (item, rater), category in labels.items():
        table[row[int(item)], col[rater]] = index.get(category, MISSING)
    return items, raters, table


def consensus_labels(labels: dict, categories: list[str]) -> tuple[dict, int]:
    """One label per item: the majority category, with the raters who gave it.

    Returns
    -------
    chosen : dict item -> (category name, tuple of raters)
        Items with a majority (a single rater's label is its own majority).
    ties : int
        Items left out because two or more categories tied.
    """
    items, raters, table = ratings_table(labels, categories)
    best = consensus(table, len(categories))
    chosen = {}
    for n, item in enumerate(items):
        if best[n] >= 0:
            chosen[item] = (categories[best[n]], tuple(r for r, c in zip(raters, table[n]) if c == best[n]))
    rated = (table >= 0).any(axis=1)
    return chosen, int((rated & (best < 0)).sum())
