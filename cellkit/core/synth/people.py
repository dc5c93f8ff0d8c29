"""A deterministic synthetic cell with people: the ground truth for view selection and 3-D lifting.

Thirteen users of different heights and gesture styles point at the table from four zones around it;
six cameras watch; a robot arm on the table and the table itself occlude. Every camera gets the
operator's OpenPose-18 skeleton with a confidence model: truncated joints (outside the image) and
joints hidden behind the table or the arm are missing or weak and noisy, joints on the far side of
the body (self-occlusion) lose confidence, and every detection gets pixel noise. World frame = table
frame as in `cellkit.core.synth.cell`: origin at the centre of the table top, z up, mm, floor at z = -800.

The cameras follow `cellkit.core.synth.default_rig`'s conventions (1280 x 720, D455-like intrinsics, two
heights) but sit where the seed's zone -> cameras map holds: on `default_rig`'s evenly spread azimuths no
operator position makes zone 3's set {C2, C3, C5} the best three views, so the map could not be true.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellkit.core.calib.calibration import CameraModel
from cellkit.core.people.keypoints import OPENPOSE18
from cellkit.core.synth.rig import TABLE_TOP_ABOVE_FLOOR_MM

FLOOR_Z_MM = -TABLE_TOP_ABOVE_FLOOR_MM

# The seed's zone -> cameras map (Section 4.3.4).
SEED_ZONE_MAP = {"1": ("cam4", "cam6"), "2": ("cam2", "cam4", "cam5"), "3": ("cam2", "cam3", "cam5"),
                 "4": ("cam1", "cam3")}
TABLE_MIN = np.array([-600.0, -400.0, FLOOR_Z_MM])
TABLE_MAX = np.array([600.0, 400.0, 0.0])
# Zone centres around the table (angle around the origin, deg): the operator faces the table.
ZONE_ANGLE_DEG = {"1": 180.0, "2": 270.0, "3": 0.0, "4": 90.0}
ZONE_DISTANCE_MM = {"1": 1100.0, "2": 900.0, "3": 1100.0, "4": 900.0}
_CAMERA_RING = (  # name, azimuth deg, distance from the table centre mm, height above the floor mm
    ("cam1", 260.0, 2600.0, 2300.0), ("cam2", 150.0, 2700.0, 2500.0), ("cam3", 225.0, 2600.0, 2200.0),
    ("cam4", 45.0, 2600.0, 2300.0), ("cam5", 120.0, 2500.0, 1900.0), ("cam6", 10.0, 2600.0, 2400.0))
_FACE = {"nose", "r_eye", "l_eye"}
_ARM_RADIUS_MM = 70.0


def people_rig() -> tuple[CameraModel, ...]:
    """The six cameras cam1..cam6 of the people cell, looking at the table, 1280 x 720."""
    K = np.array([[643.0, 0.0, 640.0], [0.0, 642.0, 360.0], [0.0, 0.0, 1.0]])
    cams = []
    for name, azimuth, radius, height in _CAMERA_RING:
        a = np.radians(azimuth)
        center = np.array([radius * np.cos(a), radius * np.sin(a), height + FLOOR_Z_MM])
        z = np.array([0.0, 0.0, 150.0]) - center
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        cams.append(CameraModel(name, (1280, 720), K.copy(), np.array([-0.045, 0.03, 0.0, 0.0, 0.0]), R, -R @ center))
    return tuple(cams)


@dataclass(frozen=True)
class PeopleDataset:
    """Synthetic multi-view pose data in memory (the io layer writes it in the data contract).

    Parameters
    ----------
    cameras : tuple of CameraModel
    frames : ndarray (F,) int
    users, zones : ndarray (F,) str
    zone_map : dict zone -> tuple of camera names
    joints : ndarray (F, 18, 3), mm
        True 3-D OpenPose-18 joints of the operator.
    keypoints : ndarray (C, F, 18, 3)
        Detected operator skeleton per camera: x px, y px, confidence; (NaN, NaN, 0) = missing.
    occluded : ndarray (C, F, 18) bool
        True where the table or the arm hides the joint from the camera.
    bystander : ndarray (C, F, 18, 3) or None
        A far bystander's detections (all missing where the bystander is out of view or absent).
    rate_hz : float
    """

    cameras: tuple
    frames: np.ndarray
    users: np.ndarray
    zones: np.ndarray
    zone_map: dict
    joints: np.ndarray
    keypoints: np.ndarray
    occluded: np.ndarray
    bystander: np.ndarray | None
    rate_hz: float = 30.0

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def labels(self) -> np.ndarray:
        """Binary (F, C) targets: camera c is in the zone map's set of the frame's zone."""
        return np.array([[c in self.zone_map[z] for c in self.names] for z in self.zones], dtype=bool)


def _skeleton(height, root, yaw, arm_phase, target, lean, pointing_side) -> np.ndarray:
    """OpenPose-18 joints (F, 18, 3) mm for per-frame root (F, 3), yaw (F,), arm phase (F,) in [0, 1]."""
    F = len(yaw)
    fwd = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(F)], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(F)], axis=1)
    up = np.array([0.0, 0.0, 1.0])
    H = height

    def at(z, lat=0.0, fw=0.0):
        return root + z * H * up + lat * H * left + fw * H * fwd

    j = {"neck": at(0.818), "nose": at(0.91, 0.0, 0.07), "r_eye": at(0.925, -0.03, 0.06),
         "l_eye": at(0.925, 0.03, 0.06), "r_ear": at(0.915, -0.065, 0.0), "l_ear": at(0.915, 0.065, 0.0),
         "r_shoulder": at(0.818, -0.115), "l_shoulder": at(0.818, 0.115), "r_hip": at(0.53, -0.06),
         "l_hip": at(0.53, 0.06), "r_knee": at(0.285, -0.06, 0.01), "l_knee": at(0.285, 0.06, 0.01),
         "r_ankle": at(0.045, -0.065), "l_ankle": at(0.045, 0.065)}
    for side, sign in (("r", -1.0), ("l", 1.0)):
        shoulder = j[f"{side}_shoulder"]
        rest = -up + 0.15 * sign * left + 0.05 * fwd
        rest = rest / np.linalg.norm(rest, axis=1, keepdims=True)
        point = target - shoulder
        point = point / np.linalg.norm(point, axis=1, keepdims=True)
        phase = arm_phase if sign == pointing_side else 0.15 * arm_phase
        d = (1 - phase)[:, None] * rest + phase[:, None] * point
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        bend = (1 - phase)[:, None] * 0.25 * fwd  # elbows bend forward at rest, straighten to point
        elbow = shoulder + 0.186 * H * d
        fore = d + bend
        j[f"{side}_elbow"] = elbow
        j[f"{side}_wrist"] = elbow + 0.146 * H * fore / np.linalg.norm(fore, axis=1, keepdims=True)
    out = np.stack([j[name] for name in OPENPOSE18.joints], axis=1)
    # lean the upper body toward the table: a rigid turn about the hips' lateral axis (bone lengths stay)
    hip = root + 0.53 * H * up
    d = out - hip[:, None, :]
    a = (d * fwd[:, None, :]).sum(-1)
    b = d[..., 2]
    upper = np.array([not n.endswith(("hip", "knee", "ankle")) for n in OPENPOSE18.joints])[None, :]
    c, s = np.cos(lean)[:, None], np.sin(lean)[:, None]
    a2, b2 = np.where(upper, a * c + b * s, a), np.where(upper, -a * s + b * c, b)
    return out + (a2 - a)[..., None] * fwd[:, None, :] + (b2 - b)[..., None] * up


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Slab test: does segment a -> b (..., 3) cross the box [lo, hi] strictly before b?"""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - a) / d
        t2 = (hi - a) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
    return (t_near <= t_far) & (t_far > 0.0) & (t_near < 0.98)


def _segment_near_polyline(a: np.ndarray, b: np.ndarray, samples: np.ndarray, radius: float) -> np.ndarray:
    """Does segment a -> b (C, F, J, 3) pass within ``radius`` of any sample point (F, S, 3) of the arm?"""
    d = b - a
    length2 = np.maximum((d * d).sum(-1), 1e-9)
    hit = np.zeros(a.shape[:-1], dtype=bool)
    for s in range(samples.shape[1]):
        p = samples[None, :, None, s, :]
        u = np.clip(((p - a) * d).sum(-1) / length2, 0.0, 0.98)
        hit |= np.linalg.norm(a + u[..., None] * d - p, axis=-1) < radius
    return hit


def robot_arm(n_frames: int, rate_hz: float) -> np.ndarray:
    """Sample points (F, 24, 3) mm along the two links of the robot arm on the table, moving over time."""
    t = np.arange(n_frames) / rate_hz
    base = np.array([250.0, 0.0, 0.0])
    shoulder = base + [0.0, 0.0, 450.0]
    yaw = 0.9 * np.sin(2 * np.pi * t / 9.0)
    pitch = -0.35 + 0.4 * np.sin(2 * np.pi * t / 5.0)
    tip = shoulder + 650.0 * np.stack([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)], 1)
    s = np.linspace(0.0, 1.0, 12)[None, :, None]
    link1 = base + s * (shoulder - base)
    link2 = shoulder[None, None] + s * (tip - shoulder)[:, None, :]
    return np.concatenate([np.broadcast_to(link1, (n_frames, 12, 3)), link2], axis=1)


def observe(cameras, joints: np.ndarray, yaw: np.ndarray, arm: np.ndarray, quality: float,
            rng: np.random.Generator, noise_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Detected skeletons (C, F, J, 3) and occlusion flags (C, F, J) of 3-D joints (F, J, 3) mm; every
    detection's pixel noise is ``noise_scale`` times the confidence model's."""
    F, J = joints.shape[:2]
    centers = np.stack([c.center for c in cameras])
    fwd = np.stack([np.cos(yaw), np.sin(yaw), np.zeros(F)], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros(F)], axis=1)
    to_cam = centers[:, None, None, :] - joints[None]
    dist = np.linalg.norm(to_cam, axis=-1)
    flat = to_cam * [1.0, 1.0, 0.0]
    flat = flat / np.maximum(np.linalg.norm(flat, axis=-1, keepdims=True), 1e-9)
    facing = (flat * fwd[None, :, None, :]).sum(-1)           # +1: the camera sees the front
    lateral = (flat * left[None, :, None, :]).sum(-1)         # +1: the camera is on the body's left
    side = np.array([1.0 if n.startswith("l_") else -1.0 if n.startswith("r_") else 0.0 for n in OPENPOSE18.joints])
    face = np.array([n in _FACE for n in OPENPOSE18.joints])

    def sigmoid(x):
        return 1.0 / (1.0 + np.exp(-x))

    vis = np.where(face, sigmoid((facing + 0.1) / 0.12), 1.0)
    vis = vis * np.where(side != 0, sigmoid((side * lateral + 0.45) / 0.15), 1.0)   # far side in profile
    vis = vis * (0.55 + 0.45 * sigmoid(facing / 0.2))                               # back views are weaker
    conf = quality * vis * np.exp(-(dist - 2500.0) / 9000.0) + rng.normal(0.0, 0.04, dist.shape)
    starts = np.broadcast_to(centers[:, None, None, :], to_cam.shape)
    ends = np.broadcast_to(joints[None], to_cam.shape)
    occluded = _segment_hits_box(starts, ends, TABLE_MIN, TABLE_MAX) | _segment_near_polyline(starts, ends, arm, _ARM_RADIUS_MM)
    dropped = occluded & (rng.random(dist.shape) < 0.6)
    conf = np.where(occluded, rng.uniform(0.05, 0.3, dist.shape), conf)
    pixels = np.stack([cam.project(joints.reshape(-1, 3)).reshape(F, J, 2) for cam in cameras])
    sigma = noise_scale * (1.5 + 6.0 * (1.0 - np.clip(conf, 0.0, 1.0)) + 20.0 * occluded)
    pixels = pixels + rng.normal(size=pixels.shape) * sigma[..., None]
    w, h = cameras[0].image_size
    inside = (pixels[..., 0] >= 0) & (pixels[..., 0] <= w - 1) & (pixels[..., 1] >= 0) & (pixels[..., 1] <= h - 1)
    conf = np.clip(conf, 0.0, 1.0)
    missing = ~inside | dropped | (conf < 0.08) | ~np.isfinite(pixels).all(-1)
    kp = np.concatenate([pixels, conf[..., None]], axis=-1)
    kp[missing] = (np.nan, np.nan, 0.0)
    return kp, occluded


def synthesize_people(seed: int = 0, n_users: int = 13, frames_per_zone: int = 25, bystander: bool = False,
                      cameras: tuple | None = None, zone_map: dict | None = None,
                      rate_hz: float = 30.0, walk_fraction: float = 0.3, noise_scale: float = 1.0) -> PeopleDataset:
    """Generate the synthetic people dataset (13 users x 4 zones x 25 frames = 1300 frames by default).

    Parameters
    ----------
    seed : int
        Everything (heights, styles, noise) follows from it.
    n_users, frames_per_zone : int
    bystander : bool
        Add a far bystander walking around the cell (a second person in the views that show them).
    cameras : tuple of CameraModel, optional
        Default `people_rig()`.
    zone_map : dict, optional
        Default the seed's map.
    walk_fraction : float
        Share of each zone's clip spent walking in from the previous zone (labelled with the new zone).
    noise_scale : float
        Factor on every detection's pixel noise (1: 4.6 px median error, about 1.1% of the operator's
        apparent height; Pose2Sim's real trial shows about 1.5%, see benchmarks/drift.py).
    """
    rng = np.random.default_rng(seed)
    cameras = people_rig() if cameras is None else tuple(cameras)
    zone_map = dict(SEED_ZONE_MAP if zone_map is None else zone_map)
    all_joints, all_yaw, users, zones = [], [], [], []
    for u in range(n_users):
        height = rng.uniform(1550.0, 1950.0)
        side = rng.choice([-1.0, 1.0], p=[0.75, 0.25])   # most users point with the right hand
        lean_max = rng.uniform(0.0, 0.35)
        speed = rng.uniform(0.7, 1.4)
        previous = None
        for zone in ZONE_ANGLE_DEG:
            a = np.radians(ZONE_ANGLE_DEG[zone] + rng.uniform(-25.0, 25.0))
            r = ZONE_DISTANCE_MM[zone] + rng.uniform(-150.0, 150.0)
            t = np.arange(frames_per_zone) / rate_hz
            # the operator walks in from the previous zone; the annotator labels the whole clip with
            # the zone of the gesture, so the first frames are ambiguous as in real annotations
            walk = np.clip(np.arange(frames_per_zone) / (walk_fraction * frames_per_zone), 0.0, 1.0)
            walk = walk * walk * (3 - 2 * walk)
            # walk around the table on an arc (polar interpolation), never through it
            a0, r0 = (a, r) if previous is None else previous
            turn = (a - a0 + np.pi) % (2 * np.pi) - np.pi
            ang, rad = a0 + walk * turn, r0 + walk * (r - r0)
            root = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.full_like(t, FLOOR_Z_MM)], 1) + np.stack(
                [25.0 * np.sin(2.1 * t + u), 25.0 * np.cos(1.7 * t + u), np.zeros_like(t)], 1)
            previous = (a, r)
            yaw = np.arctan2(-root[:, 1], -root[:, 0]) + rng.uniform(-0.35, 0.35) + 0.1 * np.sin(1.3 * t)
            target = np.array([rng.uniform(-500, 500), rng.uniform(-300, 300), 10.0])
            phase = np.clip(np.sin(np.pi * np.clip(speed * t / t[-1] * 1.2 - 0.1, 0, 1)) * 1.3, 0, 1)
            lean = lean_max * phase
            all_joints.append(_skeleton(height, root, yaw, phase, np.broadcast_to(target, root.shape), lean, side))
            all_yaw.append(yaw)
            users += [f"user{u + 1}"] * frames_per_zone
            zones += [zone] * frames_per_zone
    joints = np.concatenate(all_joints)
    yaw = np.concatenate(all_yaw)
    F = len(joints)
    arm = robot_arm(F, rate_hz)
    quality = rng.uniform(0.75, 0.92)
    keypoints, occluded = observe(cameras, joints, yaw, arm, quality, rng, noise_scale)
    extra = None
    if bystander:
        angle = np.radians(100.0) + np.arange(F) / rate_hz * 0.05
        root = np.stack([4300.0 * np.cos(angle), 4300.0 * np.sin(angle), np.full(F, FLOOR_Z_MM)], 1)
        walk = _skeleton(1750.0, root, angle + np.pi / 2, np.zeros(F), root, np.zeros(F), 1.0)
        extra, _ = observe(cameras, walk, angle + np.pi / 2, arm, quality, rng, noise_scale)
        absent = rng.random(F) < 0.3
        extra[:, absent] = (np.nan, np.nan, 0.0)
    return PeopleDataset(cameras, np.arange(F), np.array(users), np.array(zones), zone_map, joints, keypoints,
                         occluded, extra, rate_hz)
