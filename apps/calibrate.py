"""Calibration review app: ``panel serve apps/calibrate.py --args SESSION`` (or ``cellkit serve calibrate SESSION``);
``?view=rig`` shows the rig in 3-D."""

import sys

from cellkit.widgets.calib.review_page import calibrate_app

calibrate_app(sys.argv[1] if len(sys.argv) > 1 else ".").servable(title="cellkit · calibration review")
