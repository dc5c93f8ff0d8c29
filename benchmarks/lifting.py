"""3-D lifting on the synthetic people cell: the second seed's study (cameras, 2-D noise, occlusion).

    python benchmarks/lifting.py [--users 2] [--seed 0]

MPJPE (mm) and 3DPCK (150 mm) against the true joints, for the confidence-weighted DLT and for the clip
optimisation (reprojection + bone length + frame-to-frame, 25-frame windows): "opt. same" over the joints
DLT could lift, "opt. all" over every joint it returns (DLT leaves joints with < 2 views out; 3DPCK counts a
missing joint as wrong). Tables:

1. Zone-based camera selection vs every confident view, with and without the fallback.
2. Number of cameras (2 / 3 / 4 / 6) with the cell's own detections (confidence model, table and arm).
3. 2-D noise: true projections plus Gaussian noise of sigma px, every camera, confidence 1.
4. Occlusion: true projections plus 5 px noise, a share of joints hidden at random in every camera.
Seed 2 (MPI-INF-3DHP, 4 cameras): 10 px error -> 18.1 mm, 20 px -> 36.4 mm; 2 / 3 / 4 cameras ->
47.4 / 13.8 / 11.6 mm MPJPE and 96.2 / 100 / 100 % 3DPCK.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cellkit.core.people.lifting import lift_clip, mpjpe, pck3d, triangulate_clip
from cellkit.core.synth.people import synthesize_people

SUBSETS = {2: ("cam1", "cam4"), 3: ("cam1", "cam2", "cam4"), 4: ("cam1", "cam2", "cam4", "cam6"),
           6: ("cam1", "cam2", "cam3", "cam4", "cam5", "cam6")}


def scores(cameras, kp, truth, selection=None, fallback=True) -> tuple[float, float, float, float]:
    dlt = triangulate_clip(cameras, kp, selection, fallback=fallback)
    opt = lift_clip(cameras, kp, selection, window=25)
    same = np.where(np.isfinite(dlt.joints), opt.joints, np.nan)   # the joints DLT could lift
    return (mpjpe(dlt.joints, truth), pck3d(dlt.joints, truth), mpjpe(same, truth), mpjpe(opt.joints, truth),
            pck3d(opt.joints, truth))


def row(label: str, s) -> None:
    print(f"{label:<46}{s[0]:>9.1f}{100 * s[1]:>8.1f}{s[2]:>12.1f}{s[3]:>11.1f}{100 * s[4]:>8.1f}")


def header(title: str) -> None:
    print(f"\n{title}\n{'':<46}{'DLT mm':>9}{'3DPCK':>8}{'opt. same':>12}{'opt. all':>11}{'3DPCK':>8}")


def clean_views(data, cams_idx, sigma, hidden, rng) -> np.ndarray:
    """True projections with Gaussian noise, confidence 1; ``hidden`` share of joints removed per camera."""
    F, J = data.joints.shape[:2]
    kp = np.zeros((len(cams_idx), F, J, 3))
    for k, c in enumerate(cams_idx):
        px = data.cameras[c].project(data.joints.reshape(-1, 3)).reshape(F, J, 2)
        kp[k, ..., :2] = px + rng.normal(0.0, sigma, px.shape)
        kp[k, ..., 2] = 1.0
    drop = rng.random(kp.shape[:3]) < hidden
    kp[drop] = (np.nan, np.nan, 0.0)
    return kp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--users", type=int, default=2, help="users of the synthetic cell (100 frames each)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    start = time.perf_counter()
    data = synthesize_people(seed=args.seed, n_users=args.users)
    truth, names = data.joints, data.names
    print(f"synthetic cell: {len(data.frames)} frames, {len(names)} cameras, 18 joints")

    header("1. camera selection (the cell's detections)")
    row("zone map, no fallback", scores(data.cameras, data.keypoints, truth, data.labels(), fallback=False))
    row("zone map, fallback to confident views", scores(data.cameras, data.keypoints, truth, data.labels()))
    row("every confident view", scores(data.cameras, data.keypoints, truth))

    header("2. number of cameras (the cell's detections)")
    for n, subset in SUBSETS.items():
        idx = [names.index(c) for c in subset]
        row(f"{n} cameras ({', '.join(subset)})", scores([data.cameras[i] for i in idx], data.keypoints[idx], truth))

    rng = np.random.default_rng(args.seed)
    four = [names.index(c) for c in SUBSETS[4]]
    cams4 = [data.cameras[i] for i in four]
    header("3. 2-D noise (true projections + noise, 4 cameras)")
    for sigma in (0.0, 5.0, 10.0, 20.0):
        row(f"sigma {sigma:g} px", scores(cams4, clean_views(data, four, sigma, 0.0, rng), truth))

    header("4. occluded joints (5 px noise, 4 cameras, joints hidden at random per camera)")
    for hidden in (0.0, 0.1, 0.2, 0.3, 0.5):
        row(f"{100 * hidden:g} % hidden", scores(cams4, clean_views(data, four, 5.0, hidden, rng), truth))
    print(f"\n({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
