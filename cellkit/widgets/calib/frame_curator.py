"""FrameCurator: synchronised sets (rows) x cameras (columns) as thumbnails; keep or reject with a reason."""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.calib.observations import Observations
from cellkit.io.calib.store import Decisions
from cellkit.widgets._images import as_rgb, draw_corners, fit_width, jpeg_data_url, placeholder
from cellkit.widgets._tile_grid import TileGrid

SORT_KEYS = ("time", "sharpness", "area", "tilt")
SHOW = ("all", "detected", "not detected", "rejected", "undecided")


class FrameCurator(Viewer):
    """Curate calibration frames: step through synchronised sets, keep or reject sets and single views.

    Keyboard (click the grid first): Up/Down step sets, Left/Right pick the camera, ``k`` keeps and
    ``r`` rejects the selected view, Shift+K / Shift+R the whole set. Bulk actions are `BulkCurator`'s.
    """

    observations = param.ClassSelector(class_=Observations, doc="Detected corners of every view.")
    images = param.Callable(default=None, doc="images(camera, set_index) -> RGB or grey ndarray at full "
                            "resolution; may raise (the view is then flagged). None shows corners only.")
    quality = param.Dict(default={}, doc="{(camera, set_index): ViewQuality} with sharpness, area_frac, "
                         "tilt_deg, coverage_cell.")
    flags = param.Dict(default={}, doc="{(camera, set_index): message} for views that failed (corrupt "
                       "image...); the curator adds the views its loader could not read.")
    unused = param.Dict(default={}, doc="{(camera, set_index): reason} for views whose board was found but "
                        "which calibration leaves out (e.g. 'board moving', 'no new pose'); shown on their tiles.")
    missed = param.Dict(default={}, doc="{(camera, set_index): reason} for captures in which detection found no "
                        "board (e.g. 'no 7 x 4 board found', 'a grid was found ... but refused: ...'); their tiles "
                        "say which, and the full reason is their tooltip.")
    missing = param.Dict(default={}, doc="{(camera, set_index): reason} for sets that have no capture of the camera "
                         "at all (e.g. 'no cam4 capture within 60 ms of the set'); their tiles say 'missing'.")
    decisions = param.ClassSelector(class_=Decisions, default=Decisions(), doc="Every keep/reject decision; "
                                    "replaced (never mutated) on each edit, so watchers see every change.")
    set_index = param.Integer(default=0, bounds=(0, None), doc="The selected synchronised set.")
    camera = param.String(default="", doc="The selected camera.")
    reason = param.String(default="", doc="Reason recorded with the next reject.")
    rows = param.Integer(default=2, bounds=(1, 12), doc="Sets shown at once.")
    thumb_width = param.Integer(default=240, bounds=(64, 1280), doc="Thumbnail width, px.")
    filter_camera = param.String(default="", doc="Camera the 'show' filter looks at ('' = any camera).")
    show = param.Selector(default="all", objects=list(SHOW), doc="Which sets to list.")
    sort_by = param.Selector(default="time", objects=list(SORT_KEYS), doc="Order of the listed sets.")
    prefetch = param.Boolean(default=True, doc="Prepare the thumbnails of the next sets in a background thread.")
    order = param.List(default=[], item_type=int, constant=True, doc="Set indices listed, in display order.")

    def __init__(self, **params):
        self._cache: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._grid = TileGrid(on_event=self._on_grid_event, sizing_mode="stretch_width")
        self._prev = pn.widgets.Button(label="◀ Prev set", width=100)
        self._next = pn.widgets.Button(label="Next set ▶", width=100)
        self._reject_view = pn.widgets.Button(label="Reject view", color="danger", width=110)
        self._keep_view = pn.widgets.Button(label="Keep view", color="success", width=100)
        self._reject_set = pn.widgets.Button(label="Reject set", color="danger", width=100)
        self._keep_set = pn.widgets.Button(label="Keep set", color="success", width=100)
        self._status = pn.pane.Markdown("", css_classes=["ck-status"], margin=(0, 10))
        super().__init__(**params)
        self._reason = pn.widgets.TextInput.from_param(self.param.reason, placeholder="reason (e.g. blurry)",
                                                       width=200)
        if self.observations is not None and not self.camera:
            self.camera = self.observations.cameras[0]
        self._prev.on_click(lambda e: self.step(-1))
        self._next.on_click(lambda e: self.step(1))
        self._reject_view.on_click(lambda e: self.reject_view())
        self._keep_view.on_click(lambda e: self.keep_view())
        self._reject_set.on_click(lambda e: self.reject_set())
        self._keep_set.on_click(lambda e: self.keep_set())
        cameras = {"any camera": "", **{c: c for c in (self.observations.cameras if self.observations else ())}}
        filters = [
            pn.widgets.Select.from_param(self.param.show, label="Show", width=130),
            pn.widgets.Select.from_param(self.param.filter_camera, label="of camera", width=120, options=cameras),
            pn.widgets.Select.from_param(self.param.sort_by, label="Sort by", width=110),
            pn.widgets.IntInput.from_param(self.param.rows, label="Rows", width=70),
        ]
        self._layout = pn.Column(
            pn.Row(self._prev, self._next, self._reason, self._reject_view, self._keep_view, self._reject_set,
                   self._keep_set),
            pn.Row(*filters),
            self._status, self._grid, sizing_mode="stretch_width",
        )
        self._reorder()
        self._render()

    def __panel__(self):
        return self._layout

    # ---- selection and filtering ----
    def _sharpness(self, cam: str, s: int) -> float:
        q = self.quality.get((cam, s))
        return float(getattr(q, "sharpness", np.nan)) if q is not None else np.nan

    def _score(self, s: int) -> float:
        cams = [self.filter_camera] if self.filter_camera else self.observations.cameras
        attr = {"sharpness": "sharpness", "area": "area_frac", "tilt": "tilt_deg"}[self.sort_by]
        vals = [float(getattr(self.quality.get((c, s)), attr, np.nan)) for c in cams if (c, s) in self.quality]
        vals = [v for v in vals if np.isfinite(v)]
        if not vals:
            return np.inf
        # Best first: sharp, big boards first; for tilt the least tilted first.
        return min(vals) if attr == "tilt_deg" else -max(vals)

    @param.depends("observations", "show", "filter_camera", "sort_by", "decisions", "quality", watch=True)
    def _reorder(self) -> None:
        obs = self.observations
        if obs is None:
            with param.edit_constant(self):
                self.order = []
            return
        seen = obs.seen
        if self.filter_camera in obs.cameras:
            seen_any = seen[obs.index(self.filter_camera)]
            cams = [self.filter_camera]
        else:
            seen_any = seen.any(axis=0)
            cams = list(obs.cameras)
        d = self.decisions
        rejected = np.array([any(d.view_rejected(c, s) for c in cams) for s in range(obs.n_sets)], bool)
        decided = np.array([s in d.kept_sets or s in d.rejected_sets or any((c, s) in d.kept_views or
                            (c, s) in d.rejected_views for c in cams) for s in range(obs.n_sets)], bool)
        mask = {"all": np.ones(obs.n_sets, bool), "detected": seen_any, "not detected": ~seen_any,
                "rejected": rejected, "undecided": ~decided}[self.show]
        sets = [int(s) for s in np.flatnonzero(mask)]
        if self.sort_by != "time":
            sets.sort(key=lambda s: (self._score(s), s))
        with param.edit_constant(self):
            self.param.update(order=sets)

    def step(self, delta: int) -> None:
        """Move the selection ``delta`` sets along the listed order."""
        if not self.order:
            return
        pos = self.order.index(self.set_index) if self.set_index in self.order else -1
        pos = int(np.clip(pos + delta, 0, len(self.order) - 1))
        self.set_index = self.order[pos]

    def _step_camera(self, delta: int) -> None:
        cams = self.observations.cameras
        i = cams.index(self.camera) if self.camera in cams else 0
        self.camera = cams[(i + delta) % len(cams)]

    # ---- decisions (each replaces `decisions` once) ----
    def reject_view(self, camera: str | None = None, set_index: int | None = None, reason: str | None = None):
        """Reject one view (default: the selected one) with ``reason`` (default: the reason box)."""
        cam, s = camera or self.camera, self.set_index if set_index is None else set_index
        self.decisions = self.decisions.with_view(cam, s, kept=False, reason=self.reason if reason is None else reason)

    def keep_view(self, camera: str | None = None, set_index: int | None = None):
        """Mark one view (default: the selected one) as kept."""
        cam, s = camera or self.camera, self.set_index if set_index is None else set_index
        self.decisions = self.decisions.with_view(cam, s, kept=True)

    def reject_set(self, set_index: int | None = None, reason: str | None = None):
        """Reject a whole synchronised set (default: the selected one)."""
        s = self.set_index if set_index is None else set_index
        self.decisions = self.decisions.with_set(s, kept=False, reason=self.reason if reason is None else reason)

    def keep_set(self, set_index: int | None = None):
        """Mark a whole synchronised set as kept."""
        s = self.set_index if set_index is None else set_index
        self.decisions = self.decisions.with_set(s, kept=True)

    # ---- events from the browser ----
    def _on_grid_event(self, msg: dict) -> None:
        if msg.get("kind") == "click":
            s, cam = msg["key"]
            self.param.update(set_index=int(s), camera=str(cam))
            return
        key, shift = msg.get("key", ""), msg.get("shift", False)
        actions = {"ArrowDown": lambda: self.step(1), "ArrowUp": lambda: self.step(-1),
                   "ArrowRight": lambda: self._step_camera(1), "ArrowLeft": lambda: self._step_camera(-1),
                   "k": self.keep_view, "r": self.reject_view, "x": self.reject_view,
                   "K": self.keep_set, "R": self.reject_set}
        action = actions.get(key.upper() if shift else key)
        if action is not None:
            action()

    # ---- drawing ----
    def _thumbnail(self, cam: str, s: int) -> tuple[str, str]:
        """(JPEG data URL, error message or '') of one tile, cached; safe to call from the prefetch thread."""
        key = (cam, s, self.thumb_width, id(self.images), id(self.observations))
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        obs = self.observations
        w, h = obs.image_sizes[obs.index(cam)]
        corners = obs.corners[obs.index(cam), s]
        error = ""
        try:
            if self.images is None:
                raise LookupError("no image")
            image, scale = fit_width(as_rgb(self.images(cam, s)), self.thumb_width)
            tile = draw_corners(image, corners, scale) if np.isfinite(corners).any() else image
        except LookupError:
            scale = self.thumb_width / w
            tile = draw_corners(np.full((int(h * scale), self.thumb_width, 3), 30, np.uint8), corners, scale)
        except Exception as exc:  # a corrupt or missing image must not stop the curation
            error = str(exc)
            tile = placeholder(self.thumb_width, int(h * self.thumb_width / w), "cannot load image")
        value = (jpeg_data_url(tile), error)
        with self._lock:
            self._cache[key] = value
            if len(self._cache) > 512:
                self._cache.popitem(last=False)
        return value

    def _prefetch(self, sets: list[int]) -> None:
        if not self.prefetch or self.images is None or not sets:
            return
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="cellkit-thumbs")
        cams = list(self.observations.cameras)
        self._pool.submit(lambda: [self._thumbnail(c, s) for s in sets for c in cams])

    def _visible_sets(self) -> list[int]:
        order = list(self.order) or [self.set_index]
        pos = order.index(self.set_index) if self.set_index in order else 0
        start = max(0, min(pos, len(order) - self.rows))
        return order[start:start + self.rows]

    @param.depends("set_index", "camera", "order", "rows", "thumb_width", "flags", "unused", "missed", "missing",
                   "images", watch=True)
    def _render(self) -> None:
        obs = self.observations
        if obs is None:
            return
        d, seen, tiles, errors = self.decisions, obs.seen, [], {}
        visible = self._visible_sets()
        for s in visible:
            for cam in obs.cameras:
                url, error = self._thumbnail(cam, s)
                if error and (cam, s) not in self.flags:
                    errors[(cam, s)] = error
                ci = obs.index(cam)
                message = self.flags.get((cam, s)) or errors.get((cam, s))
                if message:
                    status, note = "flagged", "⚠ " + message.rsplit(": ", 1)[-1]
                elif d.view_rejected(cam, s):
                    status = "rejected"
                    note = "rejected: " + (d.rejected_sets.get(s) or d.rejected_views.get((cam, s)) or "")
                elif not seen[ci, s]:
                    status, note = "none", "no board"
                    if (cam, s) in self.missing:  # no capture at all: not a board the detector missed
                        message, note = self.missing[(cam, s)], "missing"
                    elif (cam, s) in self.unused:
                        note = "unused: " + self.unused[(cam, s)]
                    elif (cam, s) in self.missed:
                        message = self.missed[(cam, s)]
                        note = "grid refused" if "refused" in message else "no board found"
                else:
                    status = "kept" if (s in d.kept_sets or (cam, s) in d.kept_views) else ""
                    sharp = self._sharpness(cam, s)
                    note = f"sharp {sharp:.0f}" if np.isfinite(sharp) else "detected"
                    n_seen = int(np.isfinite(obs.corners[ci, s]).all(axis=-1).sum())
                    if n_seen < obs.corners.shape[2]:  # a partial view (ChArUco, occlusion): say how much
                        note += f" · {n_seen}/{obs.corners.shape[2]} corners"
                tiles.append(dict(src=url, label=f"{cam} · set {s} · {note}", status=status, title=message or "",
                                  selected=bool(s == self.set_index and cam == self.camera), key=[s, cam]))
        n_flagged = len(self.flags) + len(errors)
        pos = self.order.index(self.set_index) + 1 if self.set_index in self.order else 0
        self._status.object = (f"**set {self.set_index}** ({pos} of {len(self.order)} listed) · camera "
                               f"**{self.camera}** · {len(d.rejected_sets)} sets and {len(d.rejected_views)} views "
                               f"rejected" + (f" · ⚠ {n_flagged} views could not be read" if n_flagged else ""))
        self._grid.param.update(tiles=tiles, n_cols=len(obs.cameras), tile_width=self.thumb_width,
                                header=list(obs.cameras))
        if errors:
            self.flags = {**self.flags, **errors}  # re-renders once; the cached tiles make that cheap
        order = list(self.order)
        if visible and visible[-1] in order:
            end = order.index(visible[-1]) + 1
            start = order.index(visible[0])
            self._prefetch(order[end:end + self.rows] + order[max(0, start - 1):start])

    @param.depends("decisions", watch=True)
    def _redraw_status(self) -> None:
        self._render()
