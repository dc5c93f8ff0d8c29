"""The JSON a JS component draws: compact, NaN and infinities as null (JSON.parse throws on NaN)."""

import json
import math

import numpy as np

from cellkit.widgets._state_json import state_json
from cellkit.widgets.people._orbit_sketch import OrbitSketch
from cellkit.widgets.people.views._probability_bars import ProbabilityBars


def test_non_finite_numbers_travel_as_null():
    text = state_json([math.nan, math.inf, np.float64(1.5), np.int64(2), {"a": (1, -math.inf)}, "x", True, None])
    assert text == '[null,null,1.5,2,{"a":[1,null]},"x",true,null]'


def test_components_send_valid_json_for_a_degenerate_frame():
    bars = ProbabilityBars(cameras=["a", "b"])
    bars.show([np.nan, 0.4], [False, True], [True, False], 0.5, "p")
    assert json.loads(bars.frame)["proba"] == [None, 0.4]
    sketch = OrbitSketch()
    sketch.show_rig([[0.0, 1.0, math.nan, 2.0, "#000", 1.5]], [[math.inf, 0.0, "cam1", "#000"]])
    sketch.show_pose([], [[1.0, math.nan, "#00f"]], "3-D")
    assert json.loads(sketch.rig)["frusta"][0][2] is None and json.loads(sketch.pose)["joints"] == [[1.0, None, "#00f"]]
    assert "NaN" not in sketch.rig + sketch.pose + bars.frame and sketch.title == "3-D"
