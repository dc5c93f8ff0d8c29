"""Plain-text calibration report (the tables a user reads after `cellkit calibrate`)."""

from __future__ import annotations

import numpy as np

from cellkit.core.calib.calibration import Calibration
from cellkit.core.geometry import matrix_to_rotvec

STALE_KEY = "stale_sensors"  # metrics[STALE_KEY]: {"depth": {camera: note}, "hand_eye": note}


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return [line(header), line(["-" * w for w in widths]), *(line(r) for r in rows)]


def stale_lines(calibration: Calibration) -> list[str]:
    """One line per sensor result carried into ``calibration`` that no longer holds, with what to run
    (`cellkit.io.sensors.sensor_refresh`)."""
    stale = calibration.metrics.get(STALE_KEY) or {}
    lines = [f"STALE hand-eye: {stale['hand_eye']}"] if stale.get("hand_eye") else []
    return lines + [f"STALE depth of {camera}: {note}" for camera, note in (stale.get("depth") or {}).items()]


def format_report(calibration: Calibration) -> str:
    """Human-readable summary: warnings, cameras, uncertainty, pair table (seed Table 5.1), factory comparison.

    Parameters
    ----------
    calibration : Calibration

    Returns
    -------
    str
    """
    m = calibration.metrics
    b = calibration.board
    board = ("board " + b.describe() if b.is_charuco else f"board {b.cols} x {b.rows} inner corners, {b.square_mm:g} mm squares") if b else "no board"
    out = [
        f"cellkit calibration: {len(calibration.cameras)} cameras, {board}, "
        f"method {m.get('method', '?')}, reference {calibration.reference}",
        f"overall reprojection RMS {finite_or_nan(m.get('rms_px')):.3f} px",
    ]
    out += rigidity_lines(m)
    # First, where nobody scrolls past them: a low RMS does not make a well-determined camera.
    out += [f"WARNING: {w}" for w in calibration.warnings]
    out += ["", "cameras (camera centre in the world frame, mm)"]
    rows = []
    for cam in calibration.cameras:
        x, y, z = cam.center
        rows.append([cam.name, cam.model, f"{cam.K[0, 0]:.2f}", f"{cam.K[1, 1]:.2f}", f"{cam.K[0, 2]:.2f}", f"{cam.K[1, 2]:.2f}",
                     f"{cam.dist[0]:+.4f}", f"{finite_or_nan(cam.rms_px):.3f}", str(cam.n_views), f"{x:.1f}", f"{y:.1f}", f"{z:.1f}"])
    out += _table(["camera", "lens", "fx", "fy", "cx", "cy", "k1", "rms px", "views", "X", "Y", "Z"], rows)
    out += _lens_fit(calibration)
    out += _uncertainty(calibration)
    out += _hand_eye(calibration)
    out += depth_lines(calibration)
    stale = stale_lines(calibration)
    out += ["", *stale] if stale else []
    if calibration.pairs:
        out += ["", "camera pairs (cross-camera MSE, px^2: board pose from the first camera, corners into the second)"]
        initial = m.get("pair_mse_initial_px2", {})
        rows = [[f"{p.a}-{p.b}", str(p.n_shared), f"{finite_or_nan(p.rms_px):.3f}",
                 f"{finite_or_nan(initial.get(f'{p.a}-{p.b}')):.3f}", f"{finite_or_nan(p.mse_px2):.3f}", "yes" if p.enabled else "disabled"] for p in calibration.pairs]
        out += _table(["pair", "shared", "stereo rms", "initial MSE", "final MSE", "enabled"], rows)
    if m.get("tree"):
        out += ["", "spanning tree: " + ", ".join(f"{a}->{b}" for a, b in m["tree"])]
    comparison = m.get("factory_comparison")
    if comparison:
        out += ["", "intrinsics vs factory values (before refinement)"]
        rows = []
        for name, c in comparison.items():
            rows.append([name] + [f"{c[k]['diff_pct']:+.2f}%" if isinstance(c.get(k), dict) and "diff_pct" in c[k]
                                  else "?" for k in ("fx", "fy", "cx", "cy")])
        out += _table(["camera", "fx", "fy", "cx", "cy"], rows)
    return "\n".join(out)


def _lens_fit(calibration: Calibration) -> list[str]:
    """Residuals by image zone, close-up RMS and rejected close-ups: where a wrong lens model shows."""
    m = calibration.metrics
    radial = m.get("radial_residual_px")
    if not radial:
        return []
    rejected = {}
    for r in m.get("rejected_closeups", []):
        rejected[r["camera"]] = rejected.get(r["camera"], 0) + 1
    rows = [[name, *(f"{finite_or_nan(z.get(k)):.3f}" for k in ("inner", "middle", "outer")),
             f"{finite_or_nan(m.get('closeup_rms_px', {}).get(name)):.3f}", str(rejected.get(name, 0))]
            for name, z in radial.items()]
    return ["", "lens fit (median residual px by distance from the centre; close-ups incl. outliers and rejected)",
            *_table(["camera", "centre", "middle", "edge", "close-up rms", "rejected close-ups"], rows)]


def rigidity_lines(metrics: dict) -> list[str]:
    """Board rigidity (`cellkit.core.calib.evaluation.rigidity`) and the held-out scores of ``metrics``, when present."""
    out = []
    r = metrics.get("board_rigidity")
    if r and not r["n_pairs"]:
        out.append("board rigidity: not measured (no corner was seen by two cameras in one set"
                   + (": a one-camera session)" if len(metrics.get("per_camera_rms_px", {})) == 1 else ")"))
    elif r:
        out.append(f"board rigidity (corner distances, {r['n_pairs']} pairs in {r['n_sets']} sets): RMSE "
                   f"{finite_or_nan(r['rmse_mm']):.3f} mm, median {finite_or_nan(r['median_mm']):.3f} mm, "
                   f"bias {finite_or_nan(r['bias_mm']):+.3f} mm")
    held = metrics.get("held_out")
    if held:
        r = held["rigidity"]
        out.append(f"held-out sets ({held['n_sets']}, seed {held.get('seed', '?')}): reprojection RMS "
                   f"{finite_or_nan(held['rms_px']):.3f} px, rigidity RMSE {finite_or_nan(r['rmse_mm']):.3f} mm, "
                   f"bias {finite_or_nan(r['bias_mm']):+.3f} mm; per camera " + ", ".join(
                       f"{n} {finite_or_nan(v):.3f} px" for n, v in held["per_camera_rms_px"].items()))
    return out


def _uncertainty(calibration: Calibration) -> list[str]:
    """The 1-sigma table; nothing when no camera has a std (PSO, imported files)."""
    cams = [c for c in calibration.cameras if c.std is not None]
    if not cams:
        return []
    std = lambda v, fmt=".2f": "-" if np.isnan(v) else f"{v:{fmt}}"  # noqa: E731  (NaN: held fixed)
    rows = []
    for cam in cams:
        s = cam.std
        rot = float(np.sqrt(np.sum(np.square(s.rotation_deg))))
        rows.append([cam.name, std(s.fx), std(s.fy), std(s.cx), std(s.cy), std(s.dist[0], ".4f"),
                     std(100 * s.focal_relative(cam.K)), std(rot, ".3f"), *(std(v, ".3g") for v in s.center_mm)])
    return ["", f"uncertainty (1 sigma, px / deg / mm; pose of the reference {calibration.reference} fixed, "
                "- = held fixed)",
            *_table(["camera", "fx", "fy", "cx", "cy", "k1", "focal %", "rot deg", "X", "Y", "Z"], rows)]


def _hand_eye(calibration: Calibration) -> list[str]:
    """The hand-eye transform with its 1-sigma; nothing when none was calibrated."""
    h = calibration.hand_eye
    if h is None:
        return []
    frame = "flange" if h.mode == "eye-in-hand" else "robot base"
    rotvec = matrix_to_rotvec(h.R)
    rot_std = float(np.sqrt(np.nansum(np.square(h.rotation_std_deg))))
    return ["", f"hand-eye ({h.mode}): camera {h.camera} in the {frame} frame, x_{frame.split()[-1]} = R x_cam + t "
                f"({h.n_views} views, reprojection RMS {finite_or_nan(h.rms_px):.3f} px)",
            *_table(["", "x", "y", "z", "1 sigma"],
                    [["t mm", *(f"{v:.2f}" for v in h.t), " / ".join(f"{v:.2f}" for v in h.translation_std_mm)],
                     ["rotvec deg", *(f"{v:.3f}" for v in np.degrees(rotvec)), f"{rot_std:.3f} (angle)"]])]


def depth_lines(calibration: Calibration) -> list[str]:
    """ATOM's depth errors per RGB-D camera, before (device extrinsics) and after; nothing without depth."""
    if not calibration.depth:
        return []
    out = ["", "depth cameras (x_depth = R x_colour + t; errors as ATOM reports them, RMS)"]
    rows = []
    for r in calibration.depth:
        angle = float(np.degrees(np.linalg.norm(matrix_to_rotvec(r.depth.R @ r.nominal_R.T))))
        for when, e in (("before", r.before), ("after", r.after)):
            rows.append([r.camera if when == "before" else "", when, f"{e.orthogonal_mm:.2f}", f"{e.longitudinal_mm:.2f}",
                         f"{e.depth_to_colour_px:.2f}", str(r.n_views) if when == "before" else "",
                         "" if when == "before" else " ".join(f"{v:.1f}" for v in r.depth.t),
                         "" if when == "before" else f"{angle:.3f}", "" if when == "before" else f"{r.scale:.5f}"])
    return out + _table(["camera", "", "orthogonal mm", "longitudinal mm", "depth-colour px", "views", "t mm",
                         "moved deg", "scale"], rows)


def finite_or_nan(value) -> float:
    """Float of a metric that may be missing."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return float("nan")
    return v if np.isfinite(v) else float("nan")
