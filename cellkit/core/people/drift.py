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
a candidate once ``persist`` consecutive windows count (`cellkit.core.people.drift_verdict`); its move is
then estimated robustly (rotation and translation, or a rotation only where the clip cannot tell them
apart) from every usable frame after that, against the frames before it, and it is `moved` only if that
move is itself over the threshold and consistent across the frames after (else `suspect`, the frames
named: a burst of bad detections).

Real keypoints go in clean (`cellkit.core.people.keypoint_cleaning`: left/right swaps undone, joints gated
by confidence, by reprojection and by their own track). By default every camera is checked twice: within
the clip (against its first frames: a move during the clip) and against the calibration (a move since
calibrating, before the clip too; the threshold there at least `RIG_FACTOR` times the median disagreement
the other cameras show with the calibration anyway, detector and calibration biases the clip itself
measures), and the report says which found what.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np

from cellkit.core.errors import CellkitError
from cellkit.core.people.keypoint_cleaning import clean_keypoints
from cellkit.core.people.keypoints import normalise_missing
# the verdict's names are the drift check's too (CameraDrift for callers, the statuses, threshold_px)
from cellkit.core.people.drift_verdict import (CRITICAL, MOVED, NO_EVIDENCE, STEADY, SUSPECT,  # noqa: F401
                                               CameraDrift, DriftReport, camera_verdict, counting_windows,
                                               threshold_px, window_critical, window_limits)
from cellkit.core.people.residual_field import (REFERENCES, outside_ring, pool_dispersion, residual_field,
                                                triangulate_views, undistorted_detections, window_scan)
from cellkit.core.triangulate import REJECT_THRESHOLD_PX


#: Of flagged cameras each of which explains the others, one is taken for the moved camera only when its
#: move (displacement over its threshold) is at least this many times the next one's; else all are ambiguous.
AMBIGUOUS_RATIO = 1.2
#: A flagged camera cleared by leaving another out of the triangulation is explained only if its change
#: falls under this share of the flagged one on at least `KEPT_EVIDENCE` of its usable frames (else the
#: evidence went, not the move; on a 4-camera rig a camera keeps about 75% of them with one view less).
EXPLAINED_SHARE, KEPT_EVIDENCE = 0.5, 0.6
#: Against the calibration, a camera's threshold is at least this many times the median, over the other
#: cameras, of their typical window displacement against it (what detector and calibration disagree on
#: anyway: 11-34 px on Pose2Sim's trial with its Qualisys calibration, 5-10 px with its checkerboard one,
#: 1-2 px on the synthetic cell; a moved camera leaks into a few of the others). At 2 Pose2Sim's cam_03
#: (33 px against the Qualisys calibration, the others 11-20) is flagged unmoved; with the largest of the
#: others instead of the median, a camera moved since calibrating leaks enough into its neighbours to hide
#: (synthetic 1 deg / 20 mm found in 1 of 6; benchmarks/drift_noisy.py).
RIG_FACTOR = 3.0
#: What `detect_drift` compares with: the clip's start, the calibration, or both (the default).
COMPARISONS = REFERENCES + ("both",)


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
                 reproj_threshold_px: float = REJECT_THRESHOLD_PX, reference: str = "both",
                 schema=None, clean: bool = True) -> DriftReport:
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
        move; default learned from the clip (`threshold_px`): once the camera's reference calibrates the
        statistic, the larger of 0.15% of the image diagonal and `drift_verdict.WANDER_FACTOR` times the RMS change
        between consecutive reference blocks, before that the larger of 0.25% of the diagonal and the
        camera's keypoint noise; against the calibration at least `RIG_FACTOR` times the median misfit
        the other cameras show. The move estimated over the frames after a flag must be over it too.
    persist : int
        Consecutive counting windows that make a camera a candidate for `moved` (it must then hold up:
        `cellkit.core.people.drift_verdict`).
    min_frames : int, optional
        Usable frames a window needs (default half the window); a camera with fewer usable frames
        than ``window`` in the clip is `not enough evidence`.
    min_joints : int
        Joints a frame needs in the camera (and placed by the others) to be usable.
    reference : {"both", "start", "calibration"}
        What a window is compared with: the correction of the clip's first ``window`` usable frames (a
        move during the clip, whatever calibration and detector disagree on anyway), the calibration
        itself (a move since calibrating; its threshold at least `RIG_FACTOR` times the median disagreement
        the other cameras show with it), or both (default: a camera is moved if either finds it so, and the report
        says which; `combine_comparisons`).
    reproj_threshold_px : float
        View rejection of the other cameras' triangulation (`cellkit.core.triangulate.triangulate_rejecting`).
    schema : Schema, optional
        The keypoints' schema (which joints are mirrored, for the swap repair); default detected.
    clean : bool
        Clean the keypoints first (`cellkit.core.people.keypoint_cleaning.clean_keypoints`; the report's
        ``cleaning`` says what was repaired).

    Returns
    -------
    DriftReport

    Raises
    ------
    DriftError
        Fewer than 3 cameras, keypoints that do not fit the cameras, fewer than ``window`` frames with the
        operator in at least 3 cameras, or an operator outside the ring of cameras in every such frame.
    """
    if reference not in COMPARISONS:
        raise ValueError(f"reference must be one of {COMPARISONS}, got {reference!r}")
    if len(cameras) < 3:
        raise DriftError("the drift check needs at least 3 cameras (one left out, two to triangulate), "
                         f"got {len(cameras)}")
    kp = check_keypoints(cameras, keypoints)
    cleaning = clean_keypoints(cameras, kp, schema, min_confidence, reproj_threshold_px) if clean else None
    evidence = _evidence(cameras, kp if cleaning is None else cleaning.keypoints, window, min_confidence, min_joints)
    options = dict(window=window, critical=critical, min_shift_px=min_shift_px, persist=persist,
                   min_frames=max(window // 2, 2) if min_frames is None else int(min_frames),
                   min_joints=min_joints, reproj_threshold_px=reproj_threshold_px)
    fields: dict[tuple, object] = {}
    if reference != "both":
        return replace(_check_against(cameras, evidence, reference, fields, options), cleaning=cleaning)
    within = _check_against(cameras, evidence, "start", fields, options)
    # a camera that moved during the clip no longer fits the calibration: it leaves the others' triangulations
    # before they are checked against the calibration (else its move leaks into them)
    moved = np.array([c.status == MOVED for c in within.cameras])
    since = _check_against(cameras, evidence, "calibration", fields, options,
                           moved if len(cameras) - moved.sum() >= 3 else None)
    return replace(combine_comparisons(within, since), cleaning=cleaning)


class _Evidence(NamedTuple):
    und: np.ndarray          # (C, F, J, 2) undistorted px
    conf: np.ndarray         # (C, F, J) confidence, 0 = unused (bystander frames too)
    bystander: np.ndarray    # (F,) bool


def _evidence(cameras, kp, window, min_confidence, min_joints) -> _Evidence:
    """Undistorted detections and their weights, bystander frames set aside; DriftError without a window of
    frames that show the operator in three cameras."""
    F = kp.shape[1]
    und, conf = undistorted_detections(cameras, kp, min_confidence)
    in_view = (conf > 0).sum(2) >= min_joints                 # (C, F)
    three = in_view.sum(0) >= 3
    if three.sum() < window:
        raise DriftError(f"only {int(three.sum())} of {F} frames show the operator (>= {min_joints} joints) in at "
                         f"least 3 cameras; the drift check needs at least one window ({window} frames)")
    everyone = triangulate_views([(cam.projection_matrix, und[c], conf[c]) for c, cam in enumerate(cameras)], None,
                                 three[:, None] & np.ones(kp.shape[2], bool))
    bystander = outside_ring(cameras, everyone) & three
    if (three & ~bystander).sum() < window:
        raise DriftError(f"the person seen in {int(three.sum())} frames by >= 3 cameras stands outside the ring "
                         f"of cameras in {int(bystander.sum())} of them: everyone is a bystander, nobody operates "
                         "in the cell")
    return _Evidence(und, np.where(bystander[None, :, None], 0.0, conf), bystander)


def _rig_floor(scans, left_out) -> np.ndarray:
    """Per camera (C,): `RIG_FACTOR` times the median, over the other cameras still in, of their median window
    displacement against the calibration (0 where no other camera has one)."""
    level = np.array([np.nanmedian(s.shift) if np.isfinite(s.shift).any() else np.nan for s in scans])
    out = np.zeros(len(scans))
    for c in range(len(scans)):
        others = np.array([d != c and not left_out[d] for d in range(len(scans))]) & np.isfinite(level)
        out[c] = RIG_FACTOR * float(np.median(level[others])) if others.any() else 0.0
    return out


def _check_against(cameras, evidence: _Evidence, reference, fields, options, left_out=None) -> DriftReport:
    """The drift check against one ``reference`` ("start" or "calibration"), the moved camera attributed by
    leaving cameras out of the others' triangulations (from ``left_out`` (C,) bool on, default none);
    ``fields`` caches the residual fields."""
    und, conf = evidence.und, evidence.conf
    C = len(cameras)
    window, persist = options["window"], options["persist"]

    def check(left_out):
        """Verdict, field and window scan of every camera, the cameras ``left_out`` out of the others' joints
        (the reference's dispersion pooled over the cameras, `pool_dispersion`)."""
        raw = []
        for c in range(C):
            use = ~left_out
            use[c] = False
            key = (c,) + tuple(np.flatnonzero(use))
            if key not in fields:
                views = [(cameras[e].projection_matrix, und[e], conf[e]) for e in np.flatnonzero(use)]
                fields[key] = residual_field(cameras[c], triangulate_views(views, options["reproj_threshold_px"],
                                                                           conf[c] > 0), und[c], conf[c],
                                             options["min_joints"])
            raw.append((fields[key], window_scan(cameras[c], fields[key], window, options["min_frames"], reference)))
        scans = pool_dispersion([scan for _, scan in raw])
        floor = _rig_floor(scans, left_out) if reference == "calibration" else np.zeros(C)
        return {c: (camera_verdict(cameras[c], raw[c][0], scans[c], window, options["critical"],
                                   options["min_shift_px"], persist, floor[c]), raw[c][0], scans[c], floor[c])
                for c in range(C)}

    verdicts = _attribute(cameras, check, np.zeros(C, bool) if left_out is None else np.asarray(left_out, bool))
    fields_c = [verdicts[c][1] for c in range(C)]
    scans = [verdicts[c][2] for c in range(C)]
    shift = np.stack([s.shift for s in scans])
    stat = np.stack([s.statistic for s in scans])
    limits = np.stack([window_limits(cameras[c], scans[c], options["min_shift_px"], verdicts[c][3]) for c in range(C)])
    critical = np.stack([window_critical(s, options["critical"]) for s in scans])
    return DriftReport(tuple(verdicts[c][0] for c in range(C)), window, np.stack([f.residual for f in fields_c]),
                       shift, stat, counting_windows(limits, shift, stat, critical),
                       np.stack([f.mismatch for f in fields_c]), evidence.bystander,
                       np.stack([s.calibrated for s in scans]), reference)


def _attribute(cameras, check, left_out) -> dict:
    """Which camera moved, where several are flagged: ``check(left_out)`` gives every camera's (verdict,
    field, scan, floor) with the cameras ``left_out`` (C,) bool out of the others' triangulations (these
    first, then more).

    A moved camera shows in the others too (diluted among their views; on a 4-camera rig one of the two
    views left to each other camera: as large as in itself). Which camera moved: the one whose leaving the
    others' triangulations (for the whole clip, so that their baseline and windows are triangulated alike)
    leaves the fewest flagged (or silenced: without evidence, suspect, or steady on much less evidence or with
    much of its change left). Leaving out the flagged camera
    itself always removes its flag; the one unflagged camera that clears it explains it, and is preferred:
    the flag came from its detections (it may have moved with too few usable frames or too much noise of
    its own to show it). Such a camera is then a suspect, never steady.
    """
    C = len(cameras)
    left_out = left_out.copy()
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
            # a flagged camera left without evidence (or only suspect) is silenced, not explained: it counts as
            # still flagged; a camera newly flagged where it rests on two views (a 4-camera rig, one out) is not
            # evidence
            views = C - trial.sum() - 1
            still = sum(_silenced(verdicts[d][0], result[d][0]) if d in found else
                        (result[d][0].status == MOVED and views >= 3) for d in range(C) if not trial[d])
            ratio = verdicts[c][0].shift_px / threshold_px(cameras[c], verdicts[c][2].sigma)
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
                verdicts[d] = _demoted(verdicts[d], NO_EVIDENCE, f"ambiguous: flagged with {others}, and leaving "
                                       "either out of the triangulation clears the other; neither move clearly the "
                                       "larger")
            break
        if not flagged:
            cleared = [cameras[d].name for d in found if not _silenced(verdicts[d][0], result[d][0])]
            if not cleared:
                break
            suspects[c] = cleared
        left_out, verdicts = trial, result
    if left_out.any() and C - left_out.sum() == 3:
        # each camera still flagged rests on two views: a move of either would show in it alike
        gone = ", ".join(cameras[d].name for d in np.flatnonzero(left_out))
        for c in np.flatnonzero(~left_out):
            if verdicts[c][0].status == MOVED:
                verdicts[c] = _demoted(verdicts[c], NO_EVIDENCE, f"flagged beside {gone}, which moved: with it out of "
                                       "the triangulation two views remain, and a move of either would show here alike")
    for c, cleared in suspects.items():
        verdicts[c] = _demoted(verdicts[c], SUSPECT, f"suspect: its own windows are not significant, but leaving it "
                               f"out of the others' triangulation clears {', '.join(cleared)}, flagged with it in")
    return verdicts


def _silenced(flagged: CameraDrift, now: CameraDrift) -> bool:
    """Is a flagged camera still flagged, or only silenced, with another camera out of the triangulation: moved,
    suspect or without evidence, or steady but with a change still over `EXPLAINED_SHARE` of the flagged one
    or on under `KEPT_EVIDENCE` of its usable frames (cleared for want of evidence, not explained)?"""
    return (now.status != STEADY or not now.shift_px < EXPLAINED_SHARE * flagged.shift_px
            or now.n_frames < KEPT_EVIDENCE * flagged.n_frames)


def _demoted(entry, status, reason):
    return (replace(entry[0], status=status, first_flagged=None, reason=reason),) + tuple(entry[1:])


def _said(verdict: CameraDrift) -> str:
    return verdict.reason if verdict.reason.startswith(verdict.status) else f"{verdict.status}: {verdict.reason}"


def combine_comparisons(within: DriftReport, since: DriftReport) -> DriftReport:
    """One report from the check within the clip (``reference="start"``) and against the calibration.

    Per camera: `moved` if the clip found a move that held up, or the calibration did from the camera's
    first window on (off before the clip began, which the clip cannot see), or did later where the clip has
    no evidence; a move the calibration alone finds during the clip, where the clip says otherwise, is
    `suspect` (against a real calibration a neighbour's move leaks into a camera's triangulation on a
    4-camera rig, and the calibration's own misfit is 5-34 px). ``found_by`` says which found a move
    ("clip", "calibration"); the figures are the clip's where it found one. Otherwise `suspect` if either
    is, `steady` if either could tell, else not enough evidence. The reason gives both; the per-frame arrays
    are the clip's and ``references`` holds both reports.
    """
    cameras = []
    for a, b in zip(within.cameras, since.cameras):
        found = tuple(name for name, v in (("clip", a), ("calibration", b)) if v.status == MOVED)
        reason = f"within the clip: {_said(a)} | against the calibration: {_said(b)}"
        if b.status == MOVED and a.status in (STEADY, SUSPECT) and not b.from_start:
            b = replace(b, status=SUSPECT, first_flagged=None,
                        suspect_frames=b.suspect_frames + ((b.first_flagged,) * 2,))
            reason = (f"suspect: against the calibration moved from frame index {b.suspect_frames[-1][0]}, during the "
                      f"clip, but not within it | {reason}")
        for status in (MOVED, SUSPECT, STEADY, NO_EVIDENCE):
            pick = next((v for v in (a, b) if v.status == status), None)
            if pick is not None:
                break
        cameras.append(replace(pick, reason=reason, found_by=found if pick.status == MOVED else (),
                               suspect_frames=tuple(sorted(set(a.suspect_frames) | set(b.suspect_frames)))))
    return replace(within, cameras=tuple(cameras), reference="both",
                   references={"start": within, "calibration": since})
