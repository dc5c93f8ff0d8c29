"""The drift check's verdicts: what counts as a move in a window, and what a camera's windows say.

`cellkit.core.people.drift.detect_drift` builds the evidence (leave-one-out residual fields, window scans
with their calibration, `cellkit.core.people.residual_field`); here a window counts when its statistic
passes its threshold and its displacement matters, a camera is `moved` once ``persist`` consecutive windows
count, and its move is then estimated from every usable frame after against those before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.people.pose_correction import correction_jacobian, correction_size, fit_correction, project_pinhole
from cellkit.core.people.residual_field import NOISE_SHARE, ResidualField

MOVED, STEADY, NO_EVIDENCE = "moved", "steady", "not enough evidence"
#: Window statistic (chi-square, 3 degrees of freedom under frames as independent units) above which a
#: change counts where the camera's reference is too short to calibrate it (there the magnitude threshold
#: decides); calibrated windows have their own F-test threshold (`residual_field.window_scan`).
CRITICAL = 40.0
#: Smallest displacement that matters, as a share of the image diagonal, where the statistic is calibrated.
FLOOR_SHARE = 0.0015
#: Largest standard deviation (mm) of a move's translation for it to be reported; beyond, rotation only.
TRANSLATION_STD_MM = 15.0


@dataclass(frozen=True)
class CameraDrift:
    """The verdict on one camera.

    Parameters
    ----------
    name : str
    status : {"moved", "steady", "not enough evidence"}
    first_flagged : int or None
        Index (into the clip's frames) of the frame at which the move was first known: the last frame of
        the first window of the ``persist`` consecutive windows that counted.
    delta : ndarray (6,)
        Estimated pose correction (w rad in the camera frame, tau mm) over the frames after
        ``first_flagged`` (moved) or over the whole clip (steady); NaN without evidence.
    rotation_deg, translation_mm : float
        Size of the move: rotation angle and displacement of the camera centre. Where the translation's
        standard deviation exceeds `TRANSLATION_STD_MM` (the operator too far away, too few frames) the
        move is fitted as a rotation only and ``translation_mm`` is NaN.
    shift_px : float
        RMS displacement the correction causes on the camera's detections, px.
    statistic : float
        Largest window statistic (chi-square, 3 degrees of freedom under no move: the window fits a rotation).
    n_frames : int
        Frames usable for this camera (its operator and the others' triangulation both there).
    n_mismatched : int
        Frames set aside because this camera's operator skeleton did not match the others' (wrong pick).
    residual_px : float
        Median residual length over the usable frames before any correction, px.
    residual_direction : ndarray (2,)
        Median residual vector (detection minus projection) over the usable frames, px.
    sigma_px : float
        Robust noise per coordinate after the correction, px.
    baseline : ndarray (6,)
        The correction of the frames before the move (or the clip's first window) against the calibration
        (zero with ``reference="calibration"``): how far calibration and detections disagree anyway.
    reason : str
        Why ``not enough evidence``, or a short summary.
    """

    name: str
    status: str
    first_flagged: int | None
    delta: np.ndarray
    rotation_deg: float
    translation_mm: float
    shift_px: float
    statistic: float
    n_frames: int
    n_mismatched: int
    residual_px: float
    residual_direction: np.ndarray
    sigma_px: float
    baseline: np.ndarray
    reason: str
    model: str = ""
    """How the move was fitted: ``rotation and translation`` or ``rotation only`` ('' without evidence)."""
    calibrated_from: int | None = None
    """First frame whose window statistic the reference calibrates (None: the clip's start is too short;
    before it only a move displacing the detections by more than the keypoint noise is flagged)."""
    dispersion: float = float("nan")
    """The reference's dispersion (window statistic's scale, 1 = frames as independent as assumed) at the
    flag, or at the clip's last calibrated window; NaN where none is calibrated."""

    @property
    def moved(self) -> bool | None:
        """True / False, or None when there is not enough evidence to say."""
        return None if self.status == NO_EVIDENCE else self.status == MOVED


@dataclass(frozen=True)
class DriftReport:
    """The drift check of a clip.

    Parameters
    ----------
    cameras : tuple of CameraDrift
    window : int
        Frames per window.
    residual_px : ndarray (C, F)
        Median residual length per camera and frame, px (NaN where the frame is not usable).
    shift_px : ndarray (C, F)
        Displacement of the window correction ending at each frame, px (NaN where no window).
    statistic : ndarray (C, F)
        The window's significance statistic (NaN where no window).
    flagged : ndarray (C, F) bool
        Windows that counted (significant and large).
    mismatch : ndarray (C, F) bool
        Frames whose operator pick disagreed with the other cameras.
    bystander : ndarray (F,) bool
        Frames whose operator stands outside the ring of cameras (a bystander, not the operator).
    calibrated : ndarray (C, F) bool
        Windows whose statistic the reference calibrates (`cellkit.core.people.residual_field.pool_dispersion`).
    """

    cameras: tuple[CameraDrift, ...]
    window: int
    residual_px: np.ndarray
    shift_px: np.ndarray
    statistic: np.ndarray
    flagged: np.ndarray
    mismatch: np.ndarray
    bystander: np.ndarray
    calibrated: np.ndarray

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> CameraDrift:
        return self.cameras[self.names.index(name)]


def _first_run(flags: np.ndarray, persist: int) -> int | None:
    """Index where ``persist`` consecutive True (over the frames that have a window) first complete."""
    run = 0
    for i, f in enumerate(flags):
        run = run + 1 if f else 0
        if run >= persist:
            return i - persist + 1
    return None


def threshold_px(camera, sigma_px: float, min_shift_px: float | None = None, calibrated: bool = False) -> float:
    """Smallest window displacement (px) that counts as a move.

    ``min_shift_px`` when given. Else, for a ``calibrated`` window (its statistic scaled by the dispersion
    the camera's own reference blocks show, `cellkit.core.people.residual_field.window_scan`), the
    statistic carries the evidence and the threshold is only what matters: `FLOOR_SHARE` of the image
    diagonal (2.2 px at 1280 x 720). Otherwise the statistic is not trusted (on real detections the
    correction of an unmoved camera wanders with the pose: up to half a noise sigma, 5-7 px, on Pose2Sim's
    trial, more where a moved camera is left out and two views remain) and the threshold is the larger of
    0.25% of the diagonal and `NOISE_SHARE` of the camera's robust keypoint noise ``sigma_px``."""
    if min_shift_px is not None:
        return float(min_shift_px)
    diagonal = float(np.hypot(*camera.image_size))
    if calibrated:
        return FLOOR_SHARE * diagonal
    return max(0.0025 * diagonal, NOISE_SHARE * float(np.nan_to_num(sigma_px)))


def window_limits(camera, scan, min_shift_px) -> np.ndarray:
    """Per window (F,): the displacement threshold (`threshold_px`) that applies to it."""
    return np.where(scan.calibrated, threshold_px(camera, scan.sigma, min_shift_px, True),
                    threshold_px(camera, scan.sigma, min_shift_px))


def counting_windows(limits, shift, stat, critical):
    return (np.nan_to_num(stat) > critical) & (np.nan_to_num(shift) > limits)


def window_critical(scan, critical) -> np.ndarray:
    """Per window (F,): the window's own F-test threshold where its reference calibrates it, else ``critical``."""
    return np.where(scan.calibrated, scan.critical, critical)


def camera_verdict(camera, field: ResidualField, scan, window, critical, min_shift_px, persist) -> CameraDrift:
    shift, stat, base_end = scan.shift, scan.statistic, scan.base_end
    n = int(field.usable.sum())
    n_mis = int(field.mismatch.sum())
    ok = field.weights > 0
    P = np.where(ok[..., None], field.points, 1.0)
    r = np.where(ok[..., None], field.observed - project_pinhole(P, camera.K), np.nan)
    direction = np.nanmedian(r[ok], axis=0) if ok.any() else np.full(2, np.nan)
    residual = float(np.nanmedian(field.residual)) if n else float("nan")
    nothing = np.full(6, np.nan)

    def no_evidence(why):
        return CameraDrift(camera.name, NO_EVIDENCE, None, nothing, np.nan, np.nan, np.nan, np.nan, n, n_mis,
                           residual, direction, np.nan, nothing, why)

    if not np.isfinite(stat).any():
        need = window if base_end < 0 else 2 * window
        return no_evidence(f"{n} usable frames (operator seen here with enough joints and placed by the other "
                           f"cameras), at least {need} needed" + (f"; {n_mis} frames with another person picked"
                                                                  if n_mis else ""))
    counting = counting_windows(window_limits(camera, scan, min_shift_px), shift, stat, window_critical(scan, critical))
    idx = np.flatnonzero(np.isfinite(stat))
    start = _first_run(counting[idx], persist)
    first = None if start is None else int(idx[start + persist - 1])
    frames = np.arange(len(field.usable))
    before = np.zeros(len(frames), bool)
    if base_end >= 0:
        # every frame surely before the move (it happened within the window before it was known)
        before = frames <= (max(base_end, first - window - persist) if first is not None else base_end)
    # the move: from the frames after it was known (surely moved); no move: every frame after the baseline
    after = frames >= (first if first is not None else base_end + 1)
    fits = {}
    for dof in (6, 3):
        fit0 = fit_correction(field.points, field.observed, np.where(before[:, None], field.weights, 0.0), camera.K,
                              dof=dof) if before.any() else None
        fit = fit_correction(field.points, field.observed, np.where(after[:, None], field.weights, 0.0), camera.K,
                             dof=dof)
        fits[dof] = (fit0, fit)
    fit0, fit = fits[6]
    if fit is None:
        return no_evidence("too few joints after the baseline to fit a correction")
    cov = fit.covariance + (0.0 if fit0 is None else fit0.covariance)
    model = "rotation and translation"
    if np.sqrt(np.trace(cov[3:, 3:])) > TRANSLATION_STD_MM:
        # the operator too far from the camera (or too few frames) to tell a translation from a rotation
        fit0, fit = fits[3]
        model = "rotation only"
    baseline = np.zeros(6) if fit0 is None else fit0.delta
    rot, move = correction_size(camera, fit.delta, baseline)
    if model == "rotation only":
        move = float("nan")
    change = fit.delta - baseline
    shift_px = float(np.sqrt(np.nanmean(np.sum((correction_jacobian(P, camera.K)[ok] @ change) ** 2, -1))))
    status = MOVED if first is not None else STEADY
    summary = (f"{status}: apparent change {rot:.2f} deg / {move:.1f} mm ({model}; {shift_px:.1f} px) over "
               f"{fit.n_frames} frames" + (" against the clip's first frames" if base_end >= 0 else
                                           " against the calibration")
               + f"; largest window statistic {np.nanmax(stat):.0f}")
    calibrated = np.flatnonzero(scan.calibrated)
    at = first if first is not None else (calibrated[-1] if len(calibrated) else None)
    return CameraDrift(camera.name, status, first, change, rot, move, shift_px, float(np.nanmax(stat)), n, n_mis,
                       residual, direction, fit.sigma_px, baseline, summary, model,
                       int(calibrated[0]) if len(calibrated) else None,
                       float(scan.dispersion[at]) if at is not None and scan.calibrated[at] else float("nan"))
