"""The synthetic cells in one place: `import cellkit.synth` for the truth, the renderer and the writers.

The pieces live in their layers (`cellkit.core.synth.cell`, `cellkit.core.synth.render`, `cellkit.io.synth.session`,
`cellkit.core.synth.people`, `cellkit.io.synth.people`); this module only gathers them.
"""

from cellkit.core.synth.render import render_view
from cellkit.core.synth.cell import synthesize_cell, true_observations, truth_in_reference_frame, view_truth
from cellkit.core.synth.rig import default_rig
from cellkit.io.synth.session import compare_with_truth, read_synth_truth, write_synth_session

__all__ = ["compare_with_truth", "default_rig", "read_synth_truth", "render_view", "synthesize_cell",
           "true_observations", "truth_in_reference_frame", "view_truth", "write_synth_session"]
