"""Is the robot base's 1 sigma honest? Eye-in-hand cells with known truth, errors over their sigma.

    python benchmarks/base_in_world.py [--cells 40]

Each synthetic cell: 6 robot poses (1 mm robot noise, 0.05 px corners), a rig camera 900 mm from the
fixed board with 3 views at 0.1 px; `cellkit.core.sensors.robot_world.base_in_world_std` against the error
of the base's pose. An honest sigma gives an RMS of error / sigma near 1 per component (rotation about the
world's x, y, z; translation x, y, z). The peer: the same errors over the hand-eye fit's board-pose
sigma alone (what one would quote without the rig's side), in the same run.
"""

from __future__ import annotations

import argparse

import numpy as np

from cellkit.core.geometry import rotvec_to_matrix

# the robot base in the rig's world (x_world = R x_base + t, mm), as in tests/core/sensors/test_robot_world.py
BASE_R = rotvec_to_matrix(np.array([0.1, -0.2, 2.5]))
BASE_T = np.array([1500.0, -300.0, 20.0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cells", type=int, default=40)
    args = parser.parse_args()
    from cellkit.core.calib.calibration import Calibration
    from cellkit.core.geometry import matrix_to_rotvec
    from cellkit.core.sensors.handeye_fit import calibrate_hand_eye
    from cellkit.core.sensors.robot_world import base_in_world_std, board_pose_in_world, robot_base_in_world
    from cellkit.core.synth.handeye import rig_views_of_board, synthesize_hand_eye

    errors, sigmas, board_only = [], [], []
    for seed in range(args.cells):
        s = synthesize_hand_eye("eye-in-hand", 6, seed=seed, pixel_noise_px=0.05)
        fit = calibrate_hand_eye(s.views, s.board, s.camera.K, s.camera.dist, s.robot_R, s.robot_t, s.mode)
        rig, views = rig_views_of_board(s, BASE_R, BASE_T, 3, 0.1, np.random.default_rng(seed))
        R_w, t_w, _, cov = board_pose_in_world({"rig": views}, Calibration(s.board, "rig", (rig,)), s.board)
        R, t = robot_base_in_world((R_w, t_w), (fit.board_R, fit.board_t))
        errors.append(np.r_[np.degrees(matrix_to_rotvec(R @ BASE_R.T)), t - BASE_T])
        sigmas.append(np.r_[base_in_world_std((R_w, t_w), cov, (fit.board_R, fit.board_t), fit.board_cov)])
        board_only.append(np.r_[base_in_world_std((R_w, t_w), np.zeros((6, 6)), (fit.board_R, fit.board_t),
                                                  fit.board_cov)])
    errors, sigmas, board_only = map(np.array, (errors, sigmas, board_only))
    names = ["rot x", "rot y", "rot z", "t x", "t y", "t z"]
    print(f"{args.cells} cells; RMS of error / sigma per component (1 = honest)")
    print(f"{'':<28}" + "".join(f"{n:>8}" for n in names))
    print(f"{'base_in_world_std':<28}" + "".join(f"{v:8.2f}" for v in np.sqrt(np.mean((errors / sigmas) ** 2, axis=0))))
    print(f"{'board in base only (peer)':<28}"
          + "".join(f"{v:8.2f}" for v in np.sqrt(np.mean((errors / board_only) ** 2, axis=0))))
    print(f"{'median sigma (deg, mm)':<28}" + "".join(f"{v:8.3f}" for v in np.median(sigmas, axis=0)))
    print(f"{'RMS error (deg, mm)':<28}" + "".join(f"{v:8.3f}" for v in np.sqrt(np.mean(errors ** 2, axis=0))))


if __name__ == "__main__":
    main()
