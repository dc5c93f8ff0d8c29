"""Calibration review app: ``panel serve apps/calibrate.py --args SESSION`` (or ``cellkit serve calibrate SESSION``)."""

import sys

import panel as pn

from cellkit.widgets.review_page import review_page

pn.extension("vtk")
review_page(sys.argv[1] if len(sys.argv) > 1 else ".").servable(title="cellkit · calibration review")
