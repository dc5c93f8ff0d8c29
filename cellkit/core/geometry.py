"""Rigid transforms and the pinhole camera with a lens model (`cellkit.core.lens`), vectorised."""

from __future__ import annotations

import numpy as np

from cellkit.core.lens import distort


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for any number of rotation vectors.

    Parameters
    ----------
    rotvec : ndarray, shape (..., 3), radians

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    small = theta < 1e-12
    axis = np.where(small, 0.0, rotvec / np.where(small, 1.0, theta))
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    cross = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(axis.shape[:-1] + (3, 3))
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    eye = np.broadcast_to(np.eye(3), cross.shape)
    outer = axis[..., :, None] * axis[..., None, :]
    return c * eye + s * cross + (1.0 - c) * outer


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of `rotvec_to_matrix` for any number of rotation matrices.

    Parameters
    ----------
    R : ndarray, shape (..., 3, 3)

    Returns
    -------
    rotvec : ndarray, shape (..., 3), radians
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle of the rotation that takes ``R_b`` to ``R_a``, in degrees (shape (...))."""
    rel = np.einsum("...ij,...kj->...ik", R_a, R_b)
    cos = (np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def compose(R_ab: np.ndarray, t_ab: np.ndarray, R_bc: np.ndarray, t_bc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Chain two transforms: x_a = R_ab x_b + t_ab and x_b = R_bc x_c + t_bc give x_a = R_ac x_c + t_ac."""
    return R_ab @ R_bc, R_ab @ t_bc + t_ab


def invert(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of x' = R x + t."""
    return R.T, -R.T @ t


def camera_center(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Camera centre in world coordinates, -R^T t, shape (3,)."""
    return -R.T @ t


def fit_rigid(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (Kabsch, no scale) taking ``source`` points onto ``target`` points.

    Parameters
    ----------
    source, target : ndarray, shape (..., 3)
        Corresponding points, e.g. (F, J, 3) joints of two reconstructions, mm; pairs with a NaN in
        either are left out.

    Returns
    -------
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)
        ``target ~ source @ R.T + t``.
    """
    a = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if a.shape != b.shape:
        raise ValueError(f"source and target must have the same shape, got {a.shape} and {b.shape}")
    ok = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
    if ok.sum() < 3:
        raise ValueError(f"a rigid fit needs at least 3 point pairs finite in both, got {int(ok.sum())}")
    a, b = a[ok], b[ok]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    U, _, Vt = np.linalg.svd((a - ca).T @ (b - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


def distort_normalized(xy: np.ndarray, dist: np.ndarray, model: str = "radtan") -> np.ndarray:
    """Apply a lens model (`cellkit.core.lens`) to normalised image coordinates.

    Parameters
    ----------
    xy : ndarray, shape (..., 2)
        Normalised coordinates (X/Z, Y/Z).
    dist : ndarray, shape (n,) or broadcastable (..., n)
        The model's coefficients: radtan k1, k2, p1, p2, k3; rational k1, k2, p1, p2, k3, k4, k5, k6;
        fisheye k1, k2, k3, k4.
    model : {"radtan", "rational", "fisheye"}

    Returns
    -------
    ndarray, shape (..., 2)
    """
    return distort(xy, dist, model)


def project_points(points: np.ndarray, K: np.ndarray, dist: np.ndarray, R: np.ndarray, t: np.ndarray,
                   model: str = "radtan") -> np.ndarray:
    """Project world points into one camera (x_cam = R x_world + t).

    Parameters
    ----------
    points : ndarray, shape (n, 3), mm
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n_coefficients,)
        Of ``model`` (5 for radtan).
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,), mm
    model : {"radtan", "rational", "fisheye"}

    Returns
    -------
    pixels : ndarray, shape (n, 2)
        (x, y) pixels; NaN for points at or behind the camera plane.
    """
    cam = points @ R.T + t
    z = cam[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.where(z > 1e-9, cam[:, :2] / z, np.nan)
    xd = distort(xy, dist, model)
    u = K[0, 0] * xd[:, 0] + K[0, 1] * xd[:, 1] + K[0, 2]
    v = K[1, 1] * xd[:, 1] + K[1, 2]
    return np.stack([u, v], axis=1)
