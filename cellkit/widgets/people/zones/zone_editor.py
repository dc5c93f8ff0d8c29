"""ZoneEditor: draw and edit zone polygons on the plan of the cell or on a camera image, name the zones and
tick which cameras see each one (the zone -> cameras map); every change goes to the label store and to
the session's ``zones.json`` and ``zone_polygons.json``."""

from __future__ import annotations

import html
import time

import numpy as np
import panel as pn
import param
from bokeh.events import Tap
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.labeling.zones import PLAN, Zone, clean_name, next_zone_name, zone_order
from cellkit.io.people.zones_file import write_zones
from cellkit.widgets._images import jpeg_data_url
from cellkit.widgets.people.zones._zone_plan import camera_figure, plan_figure, plan_geometry
from cellkit.widgets.people.zones._zone_tiles import view_tile, zone_hex

NEW = "+ new zone"


class ZoneEditor(Viewer):
    """Zones of a session: polygons on the top-down plan (cameras and floor from the calibration) or on
    a camera's image, names, and the zone -> cameras map as a checkbox matrix.

    Drawing: pick the zone (or a new one), press "Draw", tap the corners on the figure, then "Finish" (or
    tap the first corner again). Editing: choose the edit tool in the figure's toolbar, press a zone to show
    its corners and drag them. Zones edited in another page replace the figure (bokeh's PolyEditTool keeps
    stale corners after a server-side update, bokeh#10670).
    """

    session = param.Parameter(doc="The cellkit.io.people.zone_session.ZoneSession (cameras, calibration, images).")
    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore the zones are kept in.")
    zones = param.List(default=[], item_type=Zone, doc="The zones in key order; replaced on every change.")
    surface = param.String(default=PLAN, doc="Where polygons are drawn: 'plan' or a camera name.")
    frame = param.Integer(default=0, doc="The frame whose picture is the background of a camera surface.")
    drawing = param.List(default=[], constant=True, doc="Corners tapped so far [(x, y), ...] while drawing.")
    message = param.String(default="", constant=True, doc="What the last change did.")
    error = param.String(default="", constant=True, doc="Why the last change failed ('' when it did not).")
    write_files = param.Boolean(default=True, doc="Write zones.json and zone_polygons.json into the session "
                                "after every change.")

    def __init__(self, **params):
        super().__init__(**params)
        s = self.session
        names = {cal: kp for kp, cal in s.calibration_cameras.items()}
        self._basis, self._cam_names, self._wedges = plan_geometry(s.calibration, names)
        self._surface = pn.widgets.Select(label="Draw on", options=[PLAN, *s.cameras], value=self.surface, width=120)
        self._target = pn.widgets.Select(label="Zone", options=[NEW], value=NEW, width=150)
        self._draw = pn.widgets.Button(label="Draw", color="primary", width=80)
        self._finish = pn.widgets.Button(label="Finish", width=80, disabled=True)
        self._cancel = pn.widgets.Button(label="Cancel", width=80, disabled=True)
        self._clear = pn.widgets.Button(label="Remove polygon", width=130)
        self._add = pn.widgets.Button(label="Add a zone", width=110)
        self._figure_pane = pn.pane.Bokeh(sizing_mode="fixed", css_classes=["ck-zone-figure"])
        self._matrix = pn.GridBox(ncols=3, css_classes=["ck-zone-matrix"])
        self._note = pn.pane.HTML("", css_classes=["ck-zone-note"], sizing_mode="stretch_width")
        self._drawing = False
        self._shown: tuple | None = None
        self._matrix_shown: tuple | None = None
        self._surface.param.watch(lambda e: setattr(self, "surface", e.new), "value")
        self._draw.on_click(lambda e: self.start_drawing())
        self._finish.on_click(lambda e: self.finish_drawing())
        self._cancel.on_click(lambda e: self.cancel_drawing())
        self._clear.on_click(lambda e: self.remove_polygon(self._target.value))
        self._add.on_click(lambda e: self.add_zone())
        hint = ("<span style='color:#555;font-size:12px'>Tick the cameras that see an operator standing in each "
                "zone: that is the zone → cameras map <code>cellkit views</code> learns from.</span>")
        how = ("<span style='color:#555;font-size:12px'><b>Draw</b>, tap the corners on the figure, then <b>Finish</b> "
               "(or tap the first corner). To move corners: pick the edit tool in the figure's toolbar, press a "
               "zone, drag its corners.</span>")
        self._layout = pn.Row(
            pn.Column(pn.Row(self._surface, self._target, pn.Column(pn.Spacer(height=18), pn.Row(
                self._draw, self._finish, self._cancel, self._clear))), pn.pane.HTML(how, width=640),
                self._figure_pane),
            pn.Column(pn.pane.HTML("<b>Zones and the cameras that see them</b>"), pn.pane.HTML(hint), self._matrix,
                      self._add, self._note, width=560),
            sizing_mode="stretch_width")
        self._rebuild_figure()
        self._rebuild_matrix()
        self._show_note()

    def __panel__(self):
        return self._layout

    # ---- edits (each one is a store transaction, then the session's files) ----
    def _commit(self, action, text: str) -> bool:
        try:
            action()
            zones = self._ordered(self.store.zones())
        except CellkitError as exc:
            self._say(error=str(exc))
            return False
        files = ""
        if self.write_files:
            try:
                written = write_zones(self.session.root, zones, self._basis)
                files = " · saved to " + ", ".join(p.name for p in written)
            except (CellkitError, OSError) as exc:
                files = f" · the session's zone files were NOT written ({exc})"
        self.zones = zones
        self._say(message=f"{text}{files} ({time.strftime('%H:%M:%S')})")
        return True

    @staticmethod
    def _ordered(zones: list[Zone]) -> list[Zone]:
        by = {z.name: z for z in zones}
        return [by[n] for n in zone_order(by)]

    def add_zone(self, name: str | None = None, cameras=(), polygon=None, surface: str | None = None) -> bool:
        """Add a zone (default name: the smallest unused number), optionally with a polygon."""
        name = next_zone_name(z.name for z in self.zones) if name is None else name
        try:
            name = clean_name(name)
        except CellkitError as exc:
            self._say(error=str(exc))
            return False
        if any(z.name == name for z in self.zones):
            self._say(error=f"a zone named {name!r} exists already")
            return False
        zone = Zone(name, tuple(cameras))
        if polygon is not None:
            zone = zone.with_polygon(surface or self.surface, polygon)
        return self._commit(lambda: self.store.save_zone(zone), f"zone {name} added")

    def rename_zone(self, old: str, new: str) -> bool:
        """Rename zone ``old`` (its labels follow)."""
        try:
            new = clean_name(new)
        except CellkitError as exc:
            self._say(error=str(exc))
            self._matrix_shown = None
            self._rebuild_matrix()
            return False
        zone = self._zone(old)
        if zone is None or new == old:
            return False
        from dataclasses import replace

        ok = self._commit(lambda: self.store.save_zone(replace(zone, name=new), old_name=old), f"zone {old} is now {new}")
        if not ok:
            self._matrix_shown = None
            self._rebuild_matrix()
        return ok

    def set_cameras(self, name: str, cameras) -> bool:
        """Set the cameras that see zone ``name``."""
        zone = self._zone(name)
        if zone is None:
            return False
        order = [c for c in self.session.cameras if c in set(cameras)]
        return self._commit(lambda: self.store.save_zone(zone.with_cameras(order)),
                            f"zone {name}: {', '.join(order) or 'no camera'}")

    def set_polygon(self, name: str, points, surface: str | None = None) -> bool:
        """Set (fewer than three points: remove) zone ``name``'s polygon on ``surface`` (default: the shown one)."""
        zone = self._zone(name)
        if zone is None:
            return False
        surface = surface or self.surface
        return self._commit(lambda: self.store.save_zone(zone.with_polygon(surface, points)),
                            f"zone {name}: polygon on {surface} saved")

    def remove_polygon(self, name: str) -> bool:
        """Remove zone ``name``'s polygon from the shown surface."""
        return name != NEW and self.set_polygon(name, [])

    def delete_zone(self, name: str) -> bool:
        """Delete zone ``name`` (refused while frames carry its label)."""
        return self._commit(lambda: self.store.delete_zone(name), f"zone {name} deleted")

    # ---- drawing by taps ----
    def start_drawing(self) -> None:
        """Begin a polygon: taps on the figure add its corners."""
        self._drawing = True
        self._set_drawing([])
        self._draw.disabled, self._finish.disabled, self._cancel.disabled = True, False, False
        self._say(message="drawing: tap the corners, then Finish (or tap the first corner again)")

    def tap(self, x: float, y: float) -> None:
        """A tap at (x, y) in the surface's coordinates; adds a corner while drawing."""
        if not self._drawing:
            return
        pts = list(self.drawing)
        if len(pts) >= 3 and self._near(pts[0], (x, y)):
            self.finish_drawing()
            return
        self._set_drawing(pts + [(float(x), float(y))])

    def finish_drawing(self) -> bool:
        """Close the polygon tapped so far: the chosen zone's polygon on this surface, or a new zone."""
        pts = list(self.drawing)
        if len(pts) < 3:
            self._say(error=f"a zone needs at least 3 corners, {len(pts)} tapped so far")
            return False
        self.cancel_drawing(quiet=True)
        target = self._target.value
        if target == NEW or self._zone(target) is None:
            return self.add_zone(polygon=pts)
        return self.set_polygon(target, pts)

    def cancel_drawing(self, quiet: bool = False) -> None:
        """Stop drawing and forget the corners tapped."""
        self._drawing = False
        self._set_drawing([])
        self._draw.disabled, self._finish.disabled, self._cancel.disabled = False, True, True
        if not quiet:
            self._say(message="drawing cancelled")

    def _near(self, a, b) -> bool:
        fig = self._figure.fig
        span = max(abs(fig.x_range.end - fig.x_range.start), abs(fig.y_range.end - fig.y_range.start))
        return float(np.hypot(a[0] - b[0], a[1] - b[1])) < 0.025 * span

    def _set_drawing(self, pts) -> None:
        with param.edit_constant(self):
            self.drawing = [tuple(p) for p in pts]
        closed = pts + pts[:1] if len(pts) >= 3 else pts
        self._figure.draft.data = dict(x=[p[0] for p in closed], y=[p[1] for p in closed])

    # ---- edits made in the browser (PolyEditTool) ----
    def _on_patches(self, attr, old, new) -> None:
        for name, xs, ys in zip(new.get("name", []), new.get("xs", []), new.get("ys", [])):
            zone = self._zone(name)
            if zone is None:
                continue
            pts = [(float(x), float(y)) for x, y in zip(np.asarray(xs, float), np.asarray(ys, float))]
            current = zone.polygon(self.surface)
            if len(pts) == len(current) and np.allclose(np.reshape(pts, (-1, 2)), np.reshape(current, (-1, 2))):
                continue
            self._browser_edit = True
            try:
                self.set_polygon(name, pts)
            finally:
                self._browser_edit = False

    _browser_edit = False

    # ---- drawing the widget ----
    def _figure_state(self) -> tuple:
        return (self.surface, self.frame if self.surface != PLAN else None,
                tuple((z.name, z.polygon(self.surface)) for z in self.zones))

    @param.depends("zones", "surface", "frame", watch=True)
    def _refresh(self) -> None:
        self._surface.value = self.surface
        options = [NEW, *[z.name for z in self.zones]]
        if self._target.options != options:
            self._target.options = options
        if self._target.value not in options:
            self._target.value = NEW
        if self._figure_state() != self._shown and not self._browser_edit:
            self._rebuild_figure()
        elif self._browser_edit:
            self._shown = self._figure_state()
            self._update_labels()
        self._rebuild_matrix()

    def _update_labels(self) -> None:
        from cellkit.widgets.people.zones._zone_plan import _zone_columns

        _, labels = _zone_columns(self.zones, self.surface)
        self._figure.labels.data = labels

    def _rebuild_figure(self) -> None:
        if self.surface == PLAN:
            zf = plan_figure(self.zones, self._basis, self._cam_names, self._wedges)
        else:
            s, cam = self.session, self.surface
            try:
                image, people = s.image(cam, self.frame), s.people(cam, self.frame)
            except CellkitError:
                image, people = None, np.zeros((0, 0, 3))
            bones = s.schema.bones if s.schema is not None else ()
            tile = view_tile(image, s.image_size(cam), 640, people, bones)
            zf = camera_figure(self.zones, cam, s.image_size(cam), jpeg_data_url(tile, 85))
        old = getattr(self, "_figure", None)
        if old is not None and self._shown is not None and self._shown[0] == self.surface:  # keep the zoom
            zf.fig.x_range.update(start=old.fig.x_range.start, end=old.fig.x_range.end)
            zf.fig.y_range.update(start=old.fig.y_range.start, end=old.fig.y_range.end)
        zf.fig.on_event(Tap, lambda event: self.tap(event.x, event.y))
        zf.patches.on_change("data", self._on_patches)
        self._figure = zf
        self._shown = self._figure_state()
        if self._drawing:
            self._set_drawing(list(self.drawing))
        self._figure_pane.object = zf.fig

    def _rebuild_matrix(self) -> None:
        cams = list(self.session.cameras)
        state = tuple((z.name, z.cameras) for z in self.zones)
        if state == self._matrix_shown:
            return
        self._matrix_shown = state
        cells = [pn.pane.HTML("<b>zone</b>", width=130)]
        cells += [pn.pane.HTML(f"<b>{html.escape(c)}</b>", width=44) for c in cams] + [pn.Spacer(width=30)]
        for i, z in enumerate(self.zones):
            name = pn.widgets.TextInput(value=z.name, width=120, styles={"border-left": f"6px solid {zone_hex(i)}"},
                                        css_classes=["ck-zone-name"])
            name.param.watch(lambda e, old=z.name: self.rename_zone(old, e.new), "value")
            cells.append(name)
            for c in cams:
                box = pn.widgets.Checkbox(value=c in z.cameras, width=44, css_classes=["ck-zone-cam"])
                box.param.watch(lambda e, zone=z.name, cam=c: self._toggle(zone, cam, e.new), "value")
                cells.append(box)
            drop = pn.widgets.Button(label="✕", width=30, color="light", css_classes=["ck-zone-delete"])
            drop.on_click(lambda e, zone=z.name: self.delete_zone(zone))
            cells.append(drop)
        self._matrix.param.update(ncols=len(cams) + 2, objects=cells)

    def _toggle(self, zone: str, cam: str, on: bool) -> None:
        z = self._zone(zone)
        if z is None:
            return
        cams = set(z.cameras) | {cam} if on else set(z.cameras) - {cam}
        self.set_cameras(zone, cams)

    def _zone(self, name: str) -> Zone | None:
        return next((z for z in self.zones if z.name == name), None)

    def _say(self, message: str | None = None, error: str = "") -> None:
        with param.edit_constant(self):
            if message is not None:
                self.message = message
            self.error = error
        self._show_note()

    def _show_note(self) -> None:
        parts = []
        if self.session.calibration is None and self.surface == PLAN:
            parts.append("<span style='color:#b35900'>No calibration in the session: the plan shows no "
                         "cameras.</span>")
        if self.error:
            parts.append(f"<span class='ck-error' style='color:#c62828'><b>{html.escape(self.error)}</b></span>")
        elif self.message:
            parts.append(f"<span class='ck-message'>{html.escape(self.message)}</span>")
        self._note.object = "<br>".join(parts)
