"""The drift check's verdicts: what counts as a move in a window, and what a camera's windows say.

`cellkit.core.people.drift.detect_drift` builds the evidence (leave-one-out residual fields, window scans
with their calibration, `cellkit.core.people.residual_field`); here a window counts when its statistic
passes its threshold and its displacement matters. ``persist`` consecutive counting windows make a
candidate move, which must then hold up: its move, estimated from every usable frame after the flag
against those before, must itself be over the threshold, and consistent across the frames after (each
quarter-window block's own change agrees with it, `CONSISTENT_SHARE` of them at least, and there are two
blocks at least). A candidate that does not hold up (a burst of swapped or noisy frames counts for a few
windows, then the camera is back where it was) makes the camera `suspect`, with the frames named; the next
candidate is tried. The threshold is learned from the clip (`WANDER_FACTOR`, `threshold_px`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from cellkit.core.people.pose_correction import correction_jacobian, correction_size, fit_correction, project_pinhole
from cellkit.core.people.residual_field import NOISE_SHARE, ResidualField

MOVED, STEADY, NO_EVIDENCE, SUSPECT = "moved", "steady", "not enough evidence", "suspect"
#: Window statistic (chi-square, 3 degrees of freedom under frames as independent units) above which a
#: change counts where the camera's reference is too short to calibrate it (there the magnitude threshold
#: decides); calibrated windows have their own F-test threshold (`residual_field.window_scan`).
CRITICAL = 40.0
#: Smallest displacement that matters, as a share of the image diagonal, where the statistic is calibrated.
FLOOR_SHARE = 0.0015
#: Largest standard deviation (mm) of a move's translation for it to be reported; beyond, rotation only.
TRANSLATION_STD_MM = 15.0
#: The threshold where the statistic is calibrated is at least this many times the clip's own wander (RMS
#: displacement between consecutive reference blocks' corrections, `residual_field.WindowScan.wander`).
WANDER_FACTOR = 2.0
#: Share of the blocks after a flag whose own change agrees with the move (`AGREEMENT` of it along it).
CONSISTENT_SHARE, AGREEMENT = 2 / 3, 0.5


@dataclass(frozen=True)
class CameraDrift:
    """The verdict on one camera.

    Parameters
    ----------
    name : str
    status : {"moved", "steady", "suspect", "not enough evidence"}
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
    threshold_px: float = float("nan")
    """The displacement threshold at the flag (or the clip's last window), px."""
    suspect_frames: tuple = ()
    """(first, last) frame indices of the windows that counted but did not hold up as a move (``suspect``;
    also listed beside a move that held up later)."""
    blocks_agreeing: tuple = (0, 0)
    """Of the blocks after the flag, how many agree with the move, and how many there are."""
    found_by: tuple = ()
    """Which comparisons found the move: ``"clip"`` (within the clip) and / or ``"calibration"``."""
    from_start: bool = False
    """Against the calibration: the camera was off before the clip began (its windows counted from within a
    window of its first on, or the frames before the flag already show the move)."""

    @property
    def moved(self) -> bool | None:
        """True / False, or None when there is not enough evidence to say (or only a suspicion)."""
        return None if self.status in (NO_EVIDENCE, SUSPECT) else self.status == MOVED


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
    reference : {"start", "calibration", "both"}
        What the windows were compared with; with "both" the per-frame arrays are the clip's (``start``)
        and ``references`` holds each comparison's own report.
    references : dict
        ``{"start": DriftReport, "calibration": DriftReport}`` with ``reference="both"``, else empty.
    cleaning : KeypointCleaning or None
        What `cellkit.core.people.keypoint_cleaning.clean_keypoints` repaired before the check.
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
    reference: str = "start"
    references: dict = field(default_factory=dict)
    cleaning: object = None

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def camera(self, name: str) -> CameraDrift:
        return self.cameras[self.names.index(name)]


def _runs(flags: np.ndarray, persist: int) -> list[tuple[int, int]]:
    """(first, last) indices of every run of at least ``persist`` consecutive True."""
    edges = np.flatnonzero(np.diff(np.r_[0, np.asarray(flags, int), 0]))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2]) if b - a >= persist]


def threshold_px(camera, sigma_px: float, min_shift_px: float | None = None, calibrated: bool = False,
                 wander_px: float = float("nan")) -> float:
    """Smallest window displacement (px) that counts as a move.

    ``min_shift_px`` when given. Else, for a ``calibrated`` window (its statistic scaled by the dispersion
    the camera's own reference blocks show, `cellkit.core.people.residual_field.window_scan`), the
    statistic carries the evidence and the threshold is what matters and what the clip's own wander allows:
    the larger of `FLOOR_SHARE` of the image diagonal (2.2 px at 1280 x 720) and `WANDER_FACTOR` times
    ``wander_px`` (the RMS change between consecutive reference blocks, pooled over the cameras).
    Otherwise the statistic is not trusted (on real detections the correction of an unmoved camera wanders
    with the pose: up to half a noise sigma, 5-7 px, on Pose2Sim's trial, more where a moved camera is left
    out and two views remain) and the threshold is the larger of 0.25% of the diagonal and `NOISE_SHARE` of
    the camera's robust keypoint noise ``sigma_px``."""
    if min_shift_px is not None:
        return float(min_shift_px)
    diagonal = float(np.hypot(*camera.image_size))
    if calibrated:
        return max(FLOOR_SHARE * diagonal, WANDER_FACTOR * float(np.nan_to_num(wander_px)))
    return max(0.0025 * diagonal, NOISE_SHARE * float(np.nan_to_num(sigma_px)))


def window_limits(camera, scan, min_shift_px, floor_px: float = 0.0) -> np.ndarray:
    """Per window (F,): the displacement threshold (`threshold_px`) that applies to it, at least ``floor_px``
    (unless ``min_shift_px`` is given)."""
    wander = scan.wander if len(scan.wander) == len(scan.calibrated) else np.full(len(scan.calibrated), np.nan)
    limits = np.array([threshold_px(camera, scan.sigma, min_shift_px, bool(cal), w)
                       for cal, w in zip(scan.calibrated, wander)])
    return limits if min_shift_px is not None else np.maximum(limits, floor_px)


def counting_windows(limits, shift, stat, critical):
    return (np.nan_to_num(stat) > critical) & (np.nan_to_num(shift) > limits)


def window_critical(scan, critical) -> np.ndarray:
    """Per window (F,): the window's own F-test threshold where its reference calibrates it, else ``critical``."""
    return np.where(scan.calibrated, scan.critical, critical)


class _Move(NamedTuple):
    """A move estimated from the frames ``after`` against those before (`_estimate`)."""

    fit: object             # CorrectionFit over the frames after
    baseline: np.ndarray    # (6,) the correction before (zero against the calibration)
    change: np.ndarray      # (6,) the move: the correction after less the baseline
    rot: float              # deg
    move: float             # mm (NaN: rotation only)
    shift_px: float         # RMS displacement of the change on the detections after
    model: str
    dof: int
    after: np.ndarray       # (F,) bool


def _estimate(camera, field: ResidualField, before: np.ndarray, after: np.ndarray) -> _Move | None:
    """The change of correction from the frames ``before`` (F,) bool (none: the calibration) to ``after``:
    rotation and translation, or a rotation only where the translation's std is over `TRANSLATION_STD_MM`."""
    fits = {}
    for dof in (6, 3):
        fit0 = fit_correction(field.points, field.observed, np.where(before[:, None], field.weights, 0.0), camera.K,
                              dof=dof) if before.any() else None
        fit = fit_correction(field.points, field.observed, np.where(after[:, None], field.weights, 0.0), camera.K,
                             dof=dof)
        fits[dof] = (fit0, fit)
    fit0, fit = fits[6]
    if fit is None:
        return None
    cov = fit.covariance + (0.0 if fit0 is None else fit0.covariance)
    dof, model = 6, "rotation and translation"
    if np.sqrt(np.trace(cov[3:, 3:])) > TRANSLATION_STD_MM:
        # the operator too far from the camera (or too few frames) to tell a translation from a rotation
        (fit0, fit), dof, model = fits[3], 3, "rotation only"
    baseline = np.zeros(6) if fit0 is None else fit0.delta
    rot, move = correction_size(camera, fit.delta, baseline)
    change = fit.delta - baseline
    ok = field.weights > 0
    P = np.where(ok[..., None], field.points, 1.0)
    shift = correction_jacobian(P, camera.K)[ok & after[:, None]] @ change
    shift_px = float(np.sqrt(np.nanmean(np.sum(shift ** 2, -1))))
    return _Move(fit, baseline, change, rot, float("nan") if dof == 3 else move, shift_px, model, dof, after)


def _block(window: int) -> int:
    """Usable frames per block of the consistency check: a quarter window (a burst of 15 frames fills one)."""
    return max(window // 4, 4)


def _agreement(camera, field: ResidualField, move: _Move, window: int) -> tuple[int, int]:
    """(agreeing, blocks): the frames after the flag in blocks of `_block` usable frames, each
    block's own change of correction against the move's (agreeing: at least `AGREEMENT` of the move's
    displacement along it)."""
    frames = np.flatnonzero(move.after & field.usable)
    size = _block(window)
    n = len(frames) // size
    if n == 0:
        return 0, 0
    ok = field.weights > 0
    A = correction_jacobian(np.where(ok[..., None], field.points, 1.0), camera.K)
    agree = 0
    for k in range(n):
        part = frames[k * size: (k + 1) * size if k < n - 1 else len(frames)]
        use = np.zeros(len(field.usable), bool)
        use[part] = True
        fit = fit_correction(field.points, field.observed, np.where(use[:, None], field.weights, 0.0), camera.K,
                             dof=move.dof)
        if fit is None:
            continue
        J = A[use[:, None] & ok]
        u, v = J @ move.change, J @ (fit.delta - move.baseline)
        agree += float(np.sum(u * v)) >= AGREEMENT * float(np.sum(u * u))
    return agree, n


def _off_before(camera, field: ResidualField, move: _Move, window: int) -> bool:
    """Against the calibration: did the frames before the flag show the move already (the camera off since
    before the clip, its first windows short of evidence)? Their own change agrees with the move (`AGREEMENT`
    of it along it), or they are fewer than a block."""
    before = ~move.after & field.usable
    if before.sum() < _block(window):
        return True
    fit = fit_correction(field.points, field.observed, np.where(before[:, None], field.weights, 0.0), camera.K,
                         dof=move.dof)
    if fit is None:
        return True
    ok = field.weights > 0
    J = correction_jacobian(np.where(ok[..., None], field.points, 1.0), camera.K)[before[:, None] & ok]
    u, v = J @ move.change, J @ (fit.delta - move.baseline)
    return float(np.sum(u * v)) >= AGREEMENT * float(np.sum(u * u))


def _why_not(move: _Move, size: str, threshold: float, agree: int, blocks: int, window: int) -> str | None:
    """Why a candidate move does not hold up (None: it does): under the threshold, too few blocks after it,
    or too few of them agreeing."""
    if move.shift_px < threshold:
        return f"the move over the frames after, {size}, is under the threshold of {threshold:.1f} px"
    if blocks < 2:
        return (f"{size} after it, {blocks} block(s) of {_block(window)} frames: too few to tell a move from a "
                "burst of bad detections")
    if agree < CONSISTENT_SHARE * blocks:
        return f"the move over the frames after, {size}, is not consistent: {agree} of {blocks} blocks agree"
    return None


def camera_verdict(camera, field: ResidualField, scan, window, critical, min_shift_px, persist,
                   floor_px: float = 0.0) -> CameraDrift:
    """One camera's verdict from its residual field and window scan (see the module): the first run of
    ``persist`` counting windows whose move holds up makes it `moved`; runs that do not make it `suspect`."""
    shift, stat, base_end = scan.shift, scan.statistic, scan.base_end
    n, n_mis = int(field.usable.sum()), int(field.mismatch.sum())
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
    limits = window_limits(camera, scan, min_shift_px, floor_px)
    counting = counting_windows(limits, shift, stat, window_critical(scan, critical))
    idx = np.flatnonzero(np.isfinite(stat))
    frames = np.arange(len(field.usable))
    against = " against the clip's first frames" if base_end >= 0 else " against the calibration"
    failed = []
    for i0, i1 in _runs(counting[idx], persist):
        first = int(idx[i0 + persist - 1])
        # every frame surely before the move (it happened within the window before it was known), and the
        # frames from the end of the first window that counted on (if it is a move, after it)
        before = frames <= max(base_end, first - window - persist) if base_end >= 0 else np.zeros(len(frames), bool)
        move = _estimate(camera, field, before, frames >= idx[i0])
        span = (int(scan.starts[idx[i0]]), int(idx[i1]))
        if move is None:
            failed.append((span, None, "too few joints after it to estimate the move", first))
            continue
        agree, blocks = _agreement(camera, field, move, window)
        size = (f"{move.rot:.2f} deg / {move.move:.1f} mm ({move.model}; {move.shift_px:.1f} px) over "
                f"{move.fit.n_frames} frames")
        why = _why_not(move, size, limits[first], agree, blocks, window)
        if why is None:
            verdict = _verdict(camera, MOVED, first, move, stat, scan, limits, n, n_mis, residual, direction,
                               f"moved: change {size}{against}; {agree} of {blocks} blocks after agree; largest "
                               f"window statistic {np.nanmax(stat):.0f}", tuple(f[0] for f in failed), (agree, blocks))
            # off before the clip: its windows counted from within a window of its first, or the frames before
            # the flag show the move already
            start = base_end < 0 and (idx[i0] <= idx[0] + window or _off_before(camera, field, move, window))
            return replace(verdict, from_start=start, found_by=("clip" if base_end >= 0 else "calibration",))
        failed.append((span, move, why, first))
    if failed:
        spans = tuple(f[0] for f in failed)
        move = next((f[1] for f in failed if f[1] is not None), None)
        if move is None:
            return no_evidence(f"suspect: windows counted, but {failed[0][2]}")
        return _verdict(camera, SUSPECT, None, move, stat, scan, limits, n, n_mis, residual, direction,
                        f"suspect: {len(spans)} run(s) of counting windows{against} that do not hold up as a move: "
                        + "; ".join(f[2] for f in failed), spans, (0, 0), at=failed[0][3])
    move = _estimate(camera, field, frames <= base_end, frames >= base_end + 1)
    if move is None:
        return no_evidence("too few joints after the baseline to fit a correction")
    return _verdict(camera, STEADY, None, move, stat, scan, limits, n, n_mis, residual, direction,
                    f"steady: apparent change {move.rot:.2f} deg / {move.move:.1f} mm ({move.model}; "
                    f"{move.shift_px:.1f} px) over {move.fit.n_frames} frames{against}; largest window statistic "
                    f"{np.nanmax(stat):.0f}", (), (0, 0))


def _verdict(camera, status, first, move, stat, scan, limits, n, n_mis, residual, direction, reason, spans, blocks,
             at=None) -> CameraDrift:
    calibrated = np.flatnonzero(scan.calibrated)
    at = first if first is not None else (at if at is not None else (calibrated[-1] if len(calibrated) else None))
    last = int(np.flatnonzero(np.isfinite(stat))[-1])
    return CameraDrift(camera.name, status, first, move.change, move.rot, move.move, move.shift_px,
                       float(np.nanmax(stat)), n, n_mis, residual, direction, move.fit.sigma_px, move.baseline,
                       reason, move.model, int(calibrated[0]) if len(calibrated) else None,
                       float(scan.dispersion[at]) if at is not None and scan.calibrated[at] else float("nan"),
                       float(limits[at if at is not None else last]), spans, blocks)
