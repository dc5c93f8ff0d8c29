"""Noise levels per group of observations (camera x synchronised views or close-ups): the outlier gate's
scale and the final bundle-adjustment pass's weights."""

from __future__ import annotations

import numpy as np


#: Fewest corners whose median residual gives a group its own noise level; smaller groups share the pooled one.
MIN_GROUP_CORNERS = 20


def group_noise(err: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """Noise per image coordinate of each group, px, shape (n_groups,), from the median residual length.

    The length of a 2-D Gaussian error with per-coordinate sigma follows a Rayleigh law whose median is
    ``sigma * sqrt(2 ln 2)``. The median keeps gross outliers from inflating the level (5 % of them
    raise it by 4 %), so it is taken before the gate: after it, the truncation would bias it low.
    Groups with fewer than `MIN_GROUP_CORNERS` corners get the level pooled over all.
    """
    rayleigh = np.sqrt(2.0 * np.log(2.0))
    noise = np.full(n_groups, float(np.median(err)) / rayleigh)
    for g in np.unique(group):
        e = err[group == g]
        if e.size >= MIN_GROUP_CORNERS:
            noise[g] = float(np.median(e)) / rayleigh
    return noise


def noise_weights(noise: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Per-observation weights 1 / sigma_g^2 for the final pass, one noise level per group g.

    Groups are (camera, synchronised view or close-up): close-ups (big, sharp boards) are often several
    times more precise than the small, distant boards of the synchronised sets, and weighting both alike
    lets the noisier views pull the intrinsics (measured on the synthetic cell: worst camera 3.4 mm with
    equal weights, 1.4 mm with intrinsics from the close-ups alone). Weights are normalised to a mean of
    1 and clipped to a factor 30 either way.
    """
    weight = 1.0 / np.maximum(noise**2, 1e-12)
    weight /= np.exp(np.mean(np.log(weight[np.unique(group)])))
    return np.clip(weight, 1.0 / 30.0, 30.0)[group]
