"""The joint bundle adjustment: the problem (bundle, board_points), its Jacobian and normal equations, the
Levenberg-Marquardt solver, per-group noise levels, the result and its uncertainty."""
