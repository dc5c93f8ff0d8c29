"""BulkCurator: decisions on many views at once, each previewed, confirmed and undone in one step."""

from __future__ import annotations

import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.calib.observations import Observations
from cellkit.io.calib.store import Decisions
from cellkit.widgets.calib.curation import (MIN_SHARED, apply_plan, describe, keep_connected, plan_keep_best,
                                            plan_reject_blurry, revert_plan)


class BulkCurator(Viewer):
    """"Reject all blurry" and "Keep best N per cell" with a preview: a click says how many views the action
    would reject and keep and whether it would cut cameras off the camera-pair graph (naming them); nothing
    changes before Apply. An action that cuts the graph offers to apply it keeping the graph connected. The
    last applied action is undone with one click (views edited since are left alone).
    """

    observations = param.ClassSelector(class_=Observations, doc="Detected corners of every view.")
    quality = param.Dict(default={}, doc="{(camera, set_index): ViewQuality} with sharpness and coverage_cell.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="Every decision; replaced (never "
                                    "mutated) when an action is applied or undone.")
    reference = param.String(default="", doc="The session's reference camera (the pinned one in `decisions` wins; "
                             "'' = the first camera): the group of the pair graph that cameras must stay joined to.")
    min_shared = param.Integer(default=MIN_SHARED, bounds=(1, None), doc="Shared sets a camera pair needs to be "
                               "an edge of the pair graph (the pipeline's rule).")
    blur_fraction = param.Number(default=0.5, bounds=(0.01, 1.0), doc="A view is blurry when its sharpness is "
                                 "under this fraction of its camera's median sharpness.")
    best_n = param.Integer(default=3, bounds=(1, None), doc="Views kept per camera and coverage cell by "
                           "'Keep best N per cell'.")
    plan = param.Parameter(default=None, constant=True, doc="The previewed BulkPlan waiting for Apply or Cancel "
                           "(None: none).")
    applied = param.Parameter(default=None, constant=True, doc="The last applied BulkPlan, which `undo` takes back "
                              "(None: nothing to undo).")

    def __init__(self, **params):
        super().__init__(**params)
        self._blurry = pn.widgets.Button(label="Reject all blurry…", width=150)
        self._fraction = pn.widgets.FloatInput.from_param(self.param.blur_fraction, label="blurry: under × median",
                                                          step=0.05, width=150)
        self._best = pn.widgets.Button(label="Keep best N per cell…", width=170)
        self._n = pn.widgets.IntInput.from_param(self.param.best_n, label="N", width=70)
        self._blurry.on_click(lambda e: self.preview_blurry())
        self._best.on_click(lambda e: self.preview_best())
        self._preview = pn.pane.Alert("", alert_type="info", visible=False, css_classes=["ck-bulk-preview"])
        self._apply = pn.widgets.Button(label="Apply", color="primary", width=220)
        self._connected = pn.widgets.Button(label="Apply, keeping the graph connected", color="success", width=330,
                                            visible=False)
        self._cancel = pn.widgets.Button(label="Cancel", width=90)
        self._apply.on_click(lambda e: self.apply())
        self._connected.on_click(lambda e: self.apply(keep_graph=True))
        self._cancel.on_click(lambda e: self.cancel())
        self._confirm = pn.Row(self._apply, self._connected, self._cancel, visible=False)
        self._done = pn.pane.Markdown("", css_classes=["ck-bulk-done"], margin=(0, 10))
        self._undo = pn.widgets.Button(label="Undo", width=90, visible=False)
        self._undo.on_click(lambda e: self.undo())
        self._repaired = None
        self._layout = pn.Column(
            pn.Row(pn.Column(pn.Spacer(height=14), self._blurry), self._fraction,
                   pn.Column(pn.Spacer(height=14), self._best), self._n,
                   pn.Column(pn.Spacer(height=14), pn.Row(self._undo, self._done))),
            self._preview, self._confirm, sizing_mode="stretch_width",
        )

    def __panel__(self):
        return self._layout

    # ---- preview ----
    def _context(self) -> dict:
        return dict(reference=self.reference or None, min_shared=self.min_shared)

    def preview_blurry(self, fraction: float | None = None):
        """Preview rejecting every view under ``fraction`` (default `blur_fraction`) of its camera's median
        sharpness; returns the BulkPlan, which `apply` applies."""
        fraction = self.blur_fraction if fraction is None else fraction
        return self._show(plan_reject_blurry(self.observations, self.quality, self.decisions, fraction,
                                             **self._context()))

    def preview_best(self, n: int | None = None):
        """Preview keeping the ``n`` (default `best_n`) sharpest views per camera and coverage cell and rejecting
        the others; returns the BulkPlan, which `apply` applies."""
        n = self.best_n if n is None else n
        return self._show(plan_keep_best(self.observations, self.quality, self.decisions, n, **self._context()))

    def _show(self, plan):
        self._repaired = None
        if plan.cut_off:
            repaired = keep_connected(self.observations, self.quality, plan, **self._context())
            self._repaired = repaired if not repaired.cut_off and not repaired.empty else None
        with param.edit_constant(self):
            self.plan = None if plan.empty else plan
        text = describe(plan, self.min_shared)
        if self._repaired is not None:
            text += (f"\n\nApplied keeping the graph connected, it rejects {len(self._repaired.rejected)} views: the "
                     "sharpest sets each cut-off camera shares with the others stay.")
        elif plan.cut_off:
            text += "\n\nNo rejection can be spared to keep the graph connected: cancel, or apply anyway."
        cut = ", ".join(plan.cut_off)
        self._apply.param.update(label=f"Apply anyway (cuts off {cut})" if cut else "Apply",
                                 color="danger" if cut else "primary", width=min(220 + 9 * len(cut), 480))
        self._connected.param.update(visible=self._repaired is not None,
                                     label="Apply, keeping the graph connected" if self._repaired is None else
                                     f"Apply, keeping the graph connected ({len(self._repaired.rejected)} views)")
        self._preview.param.update(object=text, alert_type="warning" if cut else "info", visible=True)
        self._confirm.visible = not plan.empty
        return plan

    # ---- confirm, cancel, undo ----
    def apply(self, keep_graph: bool = False):
        """Apply the previewed plan (with ``keep_graph``, its version that keeps the pair graph connected, when
        there is one); returns the plan applied, or None when nothing was previewed."""
        plan = self._repaired if keep_graph and self._repaired is not None else self.plan
        if plan is None:
            return None
        with param.edit_constant(self):
            self.param.update(plan=None, applied=plan)
        self._close_preview()
        self.decisions = apply_plan(self.decisions, plan)
        kept = f", {len(plan.kept)} kept" if plan.kept else ""
        self._done.object = f"{plan.title}: {len(plan.rejected)} views rejected{kept}."
        self._undo.param.update(visible=True, label="Undo")
        return plan

    def cancel(self) -> None:
        """Drop the previewed plan; nothing changes."""
        with param.edit_constant(self):
            self.plan = None
        self._close_preview()

    def undo(self) -> bool:
        """Take back the last applied plan (views edited since stay as they are); False when there is none."""
        plan = self.applied
        if plan is None:
            return False
        with param.edit_constant(self):
            self.applied = None
        self.decisions = revert_plan(self.decisions, plan)
        self._done.object = f"Undone: {plan.title} ({len(plan.rejected)} views back as they were)."
        self._undo.visible = False
        return True

    def _close_preview(self) -> None:
        self._repaired = None
        self._preview.visible = False
        self._confirm.visible = False
