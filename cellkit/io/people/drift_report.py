"""The drift check's report as JSON (``cellkit drift --out REPORT.json``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cellkit.core.people.drift import DriftReport
from cellkit.io.writing import replacing


def _number(value) -> float | None:
    value = float(value)
    return round(value, 4) if np.isfinite(value) else None


def _verdict(cam, frames) -> dict:
    """One comparison's verdict on a camera."""
    return {"status": cam.status, "moved": cam.moved,
            "first_flagged_frame": None if cam.first_flagged is None else int(frames[cam.first_flagged]),
            "rotation_deg": _number(cam.rotation_deg), "translation_mm": _number(cam.translation_mm),
            "shift_px": _number(cam.shift_px), "threshold_px": _number(cam.threshold_px),
            "suspect_frames": [[int(frames[a]), int(frames[b])] for a, b in cam.suspect_frames],
            "summary": cam.reason}


def drift_document(report: DriftReport, frames: list[int], calibration_names: list[str] | None = None) -> dict:
    """The report as a JSON-ready dict: per camera ``moved`` (true / false / null = not enough evidence or
    suspect), ``status``, ``first_flagged_frame`` (the frame number), ``rotation_deg``, ``translation_mm``,
    ``found_by`` (which comparisons found the move), ``suspect_frames`` ([first, last] frame numbers of
    windows that counted without holding up), each comparison's own verdict (``comparisons``: ``clip`` and
    ``calibration``, with ``reference="both"``), what the keypoint cleaning repaired and the evidence; per
    frame the residual size and flags (for plots)."""
    cameras = {}
    for c, cam in enumerate(report.cameras):
        first = None if cam.first_flagged is None else int(frames[cam.first_flagged])
        cameras[cam.name] = {
            "calibration_camera": None if calibration_names is None else calibration_names[c],
            "moved": cam.moved, "status": cam.status, "first_flagged_frame": first,
            "rotation_deg": _number(cam.rotation_deg), "translation_mm": _number(cam.translation_mm),
            "found_by": list(cam.found_by),
            "suspect_frames": [[int(frames[a]), int(frames[b])] for a, b in cam.suspect_frames],
            "comparisons": {label: _verdict(report.references[key].cameras[c], frames)
                            for label, key in (("clip", "start"), ("calibration", "calibration"))
                            if key in report.references},
            "cleaning": None if report.cleaning is None else report.cleaning.counts(c),
            "evidence": {
                "model": cam.model, "shift_px": _number(cam.shift_px), "largest_window_statistic": _number(cam.statistic),
                "usable_frames": cam.n_frames, "mismatched_frames": cam.n_mismatched,
                "median_residual_px": _number(cam.residual_px),
                "median_residual_direction_px": [_number(v) for v in cam.residual_direction],
                "noise_sigma_px": _number(cam.sigma_px),
                "threshold_px": _number(cam.threshold_px), "blocks_agreeing": list(cam.blocks_agreeing),
                "statistic_calibrated_from_frame": (None if cam.calibrated_from is None
                                                    else int(frames[cam.calibrated_from])),
                "reference_dispersion": _number(cam.dispersion),
                "correction_rotvec_rad": [_number(v) for v in cam.delta[:3]],
                "correction_translation_mm": [_number(v) for v in cam.delta[3:]],
                "baseline_rotvec_rad": [_number(v) for v in cam.baseline[:3]],
                "baseline_translation_mm": [_number(v) for v in cam.baseline[3:]],
                "summary": cam.reason,
            },
            "per_frame": {"residual_px": [_number(v) for v in report.residual_px[c]],
                          "window_shift_px": [_number(v) for v in report.shift_px[c]],
                          "flagged": [bool(v) for v in report.flagged[c]],
                          "calibrated": [bool(v) for v in report.calibrated[c]],
                          "mismatch": [bool(v) for v in report.mismatch[c]]},
        }
    return {"format": "cellkit.drift/1", "window": report.window, "reference": report.reference,
            "keypoints_cleaned": report.cleaning is not None, "frames": [int(f) for f in frames],
            "bystander_frames": [int(frames[i]) for i in np.flatnonzero(report.bystander)], "cameras": cameras}


def write_drift_report(path: str | Path, report: DriftReport, frames: list[int],
                       calibration_names: list[str] | None = None) -> Path:
    """Write `drift_document` to ``path`` (replaced atomically)."""
    path = Path(path)
    with replacing(path) as tmp:
        tmp.write_text(json.dumps(drift_document(report, frames, calibration_names), indent=1))
    return path
