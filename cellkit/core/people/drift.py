"""Has a camera moved since it was calibrated? The operator's joints, seen by the other cameras, say.

Per camera: leave it out, triangulate the operator's joints from the others, project them into it and
look at the residual field frame by frame. A camera that moved shows a field that a small correction of
its pose explains (the same over many frames); noisy or occluded joints do not (robust weights, spread
over frames), nor does a wrong operator pick (a frame whose skeleton is far from the projection, or of
another shape, is set aside as a mismatch). Over a sliding window of frames a small rotation of the camera
is fitted by weighted least squares (`cellkit.core.people.residual_field`; a small move of a camera 2-4 m
from the operator looks like one) and compared with the clip's first window (or the calibration); it
counts when it is significant against its frame-to-frame spread (a sandwich covariance with frames as the
independent units) and large enough to matter (``min_shift_px`` of displacement). Frames are not
independent (the correction wanders with the pose), so the statistic is calibrated on the clip's start:
the dispersion of consecutive reference blocks, pooled over the cameras, scales it and an F test (its
degrees of freedom from the reference's length) judges it; until a camera has enough reference blocks
the statistic is not trusted and the displacement must exceed the keypoint noise instead. A camera is
`moved` once ``persist`` consecutive windows count (`cellkit.core.people.drift_verdict`); its move is
then estimated robustly (rotation and translation, or a rotation only where the clip cannot tell them
apart) from every usable frame after that, against the frames before it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoints import normalise_missing
# the verdict's names are the drift check's too (CameraDrift for callers, the statuses, threshold_px)
from cellkit.core.people.drift_verdict import (CRITICAL, MOVED, NO_EVIDENCE, STEADY, CameraDrift,  # noqa: F401
                                               DriftReport, camera_verdict, counting_windows, threshold_px,
                                               window_critical, window_limits)
from cellkit.core.people.residual_field import (REFERENCES, outside_ring, pool_dispersion, residual_field,
                                                triangulate_views, undistorted_detections, window_scan)
from cellkit.core.triangulate import REJECT_THRESHOLD_PX


#: Of flagged cameras each of which explains the others, one is taken for the moved camera only when its
#: move (displacement over its threshold) is at least this many times the next one's; else all are ambiguous.
AMBIGUOUS_RATIO = 1.2


class DriftError(CellkitError):
    """The keypoints cannot say whether a camera moved (wrong rig, too few frames, nobody in the cell)."""


def check_keypoints(cameras, keypoints: np.ndarray) -> np.ndarray:
    """Validate (C, F, J, 3) operator keypoints against the cameras; returns them with missing joints normalised.

    Raises
    ------
    DriftError
        A shape that does not fit, or detections outside a camera's image (keypoints of another rig).
    """
    kp = normalise_missing(keypoints)
    if kp.ndim != 4 or kp.shape[0] != len(cameras) or kp.shape[-1] != 3:
        raise DriftError(f"keypoints must be (n_cameras={len(cameras)}, n_frames, n_joints, 3), got {kp.shape}")
    for c, cam in enumerate(cameras):
        xy = kp[c, ..., :2][kp[c, ..., 2] > 0]
        if not len(xy):
            continue
        w, h = cam.image_size
        far = max(w, h) * 0.05  # joints a little outside the image (extrapolated) are normal
        outside = (xy[:, 0] < -far) | (xy[:, 0] > w + far) | (xy[:, 1] < -far) | (xy[:, 1] > h + far)
        if outside.mean() > 0.01:
            raise DriftError(f"camera {cam.name}: {100 * outside.mean():.0f}% of the keypoints lie outside its "
                             f"{w} x {h} image (up to x = {np.max(xy[:, 0]):.0f}, y = {np.max(xy[:, 1]):.0f} px): "
                             "keypoints of another rig or camera?")
    return kp


def detect_drift(cameras, keypoints: np.ndarray, window: int = 30, min_confidence: float = 0.3,
                 critical: float = CRITICAL, min_shift_px: float | None = None, persist: int = 5,
                 min_frames: int | None = None, min_joints: int = 6,
                 reproj_threshold_px: float = REJECT_THRESHOLD_PX, reference: str = "start") -> DriftReport:
    """Check every camera of a clip against the others with the operator's keypoints.

    Parameters
    ----------
    cameras : sequence of CameraModel (C >= 3)
    keypoints : ndarray (C, F, J, 3)
        The operator's skeleton per camera and frame (distorted px, confidence); (NaN, NaN, 0) = missing.
    window : int
        Frames per sliding window.
    min_confidence : float
        Detections below it are not used.
    critical : float
        Window statistic (chi-square, 3 degrees of freedom under no move) above which a correction is
        significant where the camera's reference blocks are too few to calibrate it; high, since frames
        are not independent (a calibrated window has its own F-test threshold).
    min_shift_px : float, optional
        Smallest displacement (px, RMS over the window's detections) of a correction that counts as a
        move; default `threshold_px`: 0.15% of the image diagonal once the camera's reference calibrates
        the statistic, before that the larger of 0.25% of the diagonal and the camera's keypoint noise.
    persist : int
        Consecutive counting windows that make a camera `moved`.
    min_frames : int, optional
        Usable frames a window needs (default half the window); a camera with fewer usable frames
        than ``window`` in the clip is `not enough evidence`.
    min_joints : int
        Joints a frame needs in the camera (and placed by the others) to be usable.
    reference : {"start", "calibration"}
        What a window is compared with: the correction of the clip's first ``window`` usable frames
        (default: a move during the clip, whatever calibration and detector disagree on anyway), or the
        calibration itself (a move since calibrating; only where the calibration fits the detections to
        within ``min_shift_px``, e.g. the synthetic cell).
    reproj_threshold_px : float
        View rejection of the other cameras' triangulation (`cellkit.core.triangulate.triangulate_rejecting`).

    Returns
    -------
    DriftReport

    Raises
    ------
    DriftError
        Fewer than 3 cameras, keypoints that do not fit the cameras, fewer than ``window`` frames with the
        operator in at least 3 cameras, or an operator outside the ring of cameras in every such frame.
    """
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")
    if len(cameras) < 3:
        raise DriftError(f"the drift check needs at least 3 cameras (one left out, two to triangulate), got {len(cameras)}")
    kp = check_keypoints(cameras, keypoints)
    C, F = kp.shape[:2]
    min_frames = max(window // 2, 2) if min_frames is None else int(min_frames)
    und, conf = undistorted_detections(cameras, kp, min_confidence)
    in_view = (conf > 0).sum(2) >= min_joints                 # (C, F)
    three = in_view.sum(0) >= 3
    if three.sum() < window:
        raise DriftError(f"only {int(three.sum())} of {F} frames show the operator (>= {min_joints} joints) in at "
                         f"least 3 cameras; the drift check needs at least one window ({window} frames)")
    everyone = triangulate_views([(cam.projection_matrix, und[c], conf[c]) for c, cam in enumerate(cameras)], None,
                            three[:, None] & np.ones(kp.shape[2], bool))
    bystander = outside_ring(cameras, everyone) & three
    if not (three & ~bystander).any() or (three & ~bystander).sum() < window:
        raise DriftError(f"the person seen in {int(three.sum())} frames by >= 3 cameras stands outside the ring "
                         f"of cameras in {int(bystander.sum())} of them: everyone is a bystander, nobody operates "
                         "in the cell")
    conf = np.where(bystander[None, :, None], 0.0, conf)
    cache: dict[tuple, tuple] = {}

    def check(left_out):
        """Verdict, field and window scan of every camera, the cameras ``left_out`` out of the others' joints
        (the reference's dispersion pooled over the cameras, `pool_dispersion`)."""
        raw = []
        for c in range(C):
            use = ~left_out
            use[c] = False
            key = (c,) + tuple(np.flatnonzero(use))
            if key not in cache:
                views = [(cameras[e].projection_matrix, und[e], conf[e]) for e in np.flatnonzero(use)]
                field = residual_field(cameras[c], triangulate_views(views, reproj_threshold_px, conf[c] > 0), und[c],
                                       conf[c], min_joints)
                cache[key] = (field, window_scan(cameras[c], field, window, min_frames, reference))
            raw.append(cache[key])
        scans = pool_dispersion([scan for _, scan in raw])
        return {c: (camera_verdict(cameras[c], raw[c][0], scans[c], window, critical, min_shift_px, persist), raw[c][0],
                    scans[c]) for c in range(C)}

    # A moved camera shows in the others too (diluted among their views; on a 4-camera rig one of the two
    # views left to each other camera: as large as in itself). Which camera moved: the one whose leaving the
    # others' triangulations (for the whole clip, so that their baseline and windows are triangulated alike)
    # leaves the fewest flagged (or silenced: without evidence once it is out). Leaving out the flagged
    # camera itself always removes its flag; the one unflagged camera that clears it explains it, and is
    # preferred: the flag came from its detections (it may have moved with too few usable frames or too much
    # noise of its own to show it). Such a camera is then a suspect, not enough evidence, never steady.
    left_out = np.zeros(C, bool)
    verdicts = check(left_out)
    suspects = {}
    while True:
        found = [c for c in range(C) if verdicts[c][0].status == MOVED and not left_out[c]]
        if not found or left_out.sum() >= C - 3:   # two cameras must be left to triangulate
            break
        trials = []
        for c in np.flatnonzero(~left_out):
            trial = left_out.copy()
            trial[c] = True
            result = check(trial)
            # a flagged camera left without evidence is silenced, not explained: it counts as still flagged;
            # a camera newly flagged where it rests on two views (a 4-camera rig, one out) is not evidence
            views = C - trial.sum() - 1
            still = sum(result[d][0].status in (MOVED, NO_EVIDENCE) if d in found else
                        (result[d][0].status == MOVED and views >= 3) for d in range(C) if not trial[d])
            ratio = verdicts[c][0].shift_px / threshold_px(cameras[c], verdicts[c][2].sigma, min_shift_px)
            trials.append((still, c in found, -np.nan_to_num(ratio), c, trial, result))
        best = [t for t in trials if t[0] == min(t[0] for t in trials)]
        explaining = [t for t in best if not t[1]]
        # an unflagged camera explains the flags only if it alone does: where several do, the evidence is
        # fragile (any view less and it falls below), and the flagged cameras' own sizes decide
        still, flagged, size, c, trial, result = (explaining[0] if len(explaining) == 1 else
                                                  min([t for t in best if t[1]] or best, key=lambda t: t[:4]))
        rivals = [t[3] for t in best if t[1] and t[3] != c and -t[2] * AMBIGUOUS_RATIO > -size]
        if flagged and rivals:
            # flagged cameras each of which, left out, clears the others, none clearly the larger move:
            # which one moved the clip cannot say
            for d in [c] + rivals:
                others = ", ".join(cameras[e].name for e in [c] + rivals if e != d)
                verdicts[d] = (replace(verdicts[d][0], status=NO_EVIDENCE, first_flagged=None,
                                       reason=f"ambiguous: flagged with {others}, and leaving either out of the "
                                              "triangulation clears the other; neither move clearly the larger"),
                               ) + verdicts[d][1:]
            break
        if not flagged:
            cleared = [cameras[d].name for d in found if result[d][0].status == STEADY]
            if not cleared:
                break
            suspects[c] = cleared
        left_out, verdicts = trial, result
    if left_out.any() and C - left_out.sum() == 3:
        # each camera still flagged rests on two views: a move of either would show in it alike
        gone = ", ".join(cameras[d].name for d in np.flatnonzero(left_out))
        for c in np.flatnonzero(~left_out):
            if verdicts[c][0].status == MOVED:
                verdict = replace(verdicts[c][0], status=NO_EVIDENCE, first_flagged=None,
                                  reason=f"flagged beside {gone}, which moved: with it out of the triangulation two "
                                         "views remain, and a move of either would show here alike")
                verdicts[c] = (verdict,) + verdicts[c][1:]
    for c, cleared in suspects.items():
        verdict = replace(verdicts[c][0], status=NO_EVIDENCE, first_flagged=None,
                          reason=f"suspect: its own windows are not significant, but leaving it out of the others' "
                                 f"triangulation clears {', '.join(cleared)}, flagged with it in")
        verdicts[c] = (verdict,) + verdicts[c][1:]
    results = tuple(verdicts[c][0] for c in range(C))
    fields = [verdicts[c][1] for c in range(C)]
    scans = [verdicts[c][2] for c in range(C)]
    shift = np.stack([s.shift for s in scans])
    stat = np.stack([s.statistic for s in scans])
    limits = np.stack([window_limits(cam, s, min_shift_px) for cam, s in zip(cameras, scans)])
    return DriftReport(results, window, np.stack([f.residual for f in fields]), shift, stat,
                       counting_windows(limits, shift, stat, np.stack([window_critical(s, critical) for s in scans])),
                       np.stack([f.mismatch for f in fields]),
                       bystander, np.stack([s.calibrated for s in scans]))
