"""ViewSelectionInspector: step through a people session and see which cameras the forest selects.

Per frame: every camera's picture (or an empty canvas) with the operator's skeleton (joint confidence as
colour, other people grey), the probability of every camera as bars against an adjustable threshold,
selected against labelled cameras, the frame's nDCG, and the skeleton lifted from the selected views
beside the calibrated rig. A timeline of the clip shows what was selected in every frame and where the
selection and the labels disagree; a click there jumps to the frame.
"""

from __future__ import annotations

import html
import threading
from functools import partial
import traceback

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.lifting import triangulate_clip
from cellkit.core.people.operator import operator_keypoints
from cellkit.core.people.view_scores import ViewScores, score_views
from cellkit.io.people.people_session import PeopleSession
from cellkit.widgets.people.views._tile_maker import TileMaker, next_frames
from cellkit.widgets.people.views._timeline import Timeline
from cellkit.widgets.people.views._inspector_tiles import InspectorTiles
from cellkit.widgets.people.views._probability_bars import ProbabilityBars
from cellkit.widgets.keyboard import KeyListener
from cellkit.widgets.people.skeleton_view import SkeletonView3D

# frame colour and CSS state of a tile: selected and labelled, selected only, labelled only, neither;
# selected / not selected in a frame without labels
STATES = {"both": "#28aa3c", "extra": "#fa9600", "missed": "#e12828", "none": "#555555", "chosen": "#2878fa",
          "unlabelled": "#555555"}
KEYS = ["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "Home", "End", " ", "n", "p"]
HELP = ("keys: ←/→ step (Shift: 10), space play/pause, ↑/↓ threshold ±0.05, n/p next/previous disagreement, "
        "Home/End first/last · click a view to highlight its camera in 3-D")


class ViewSelectionInspector(Viewer):
    """Inspect per-frame camera view selection over a `cellkit.io.people.people_session.PeopleSession`.

    On open it scores the clip: with ``model`` its probabilities, otherwise forests trained on the
    session's labels with each user's frames held out (``n_folds``), otherwise (no labels) the
    training-free confidence score; in a served page training runs in the background behind a progress
    bar. Keyboard: see ``HELP`` (page-wide while ``hotkeys``).
    """

    session = param.ClassSelector(class_=PeopleSession,
                                  doc="The people session (keypoints, pictures, calibration, labels).")
    scores = param.ClassSelector(class_=ViewScores, default=None, allow_None=True,
                                 doc="The probabilities and labels shown; None until computed on open.")
    keypoints = param.Array(default=None, allow_None=True, doc="The operator's OpenPose-18 skeletons (C, F, 18, 3) "
                            "in the session's camera and frame order; None: picked with operator_rule on open.")
    model = param.Parameter(default=None, doc="A trained ViewSelector (cellkit.io.people.models.load_view_model) to use "
                            "instead of training; None trains on the session's labels.")
    n_folds = param.Integer(default=3, bounds=(0, None), doc="Folds of users for the forests trained on open: every "
                            "frame is scored by forests that never saw its user (0: one forest on every labelled "
                            "frame, which scores its own training data; at least the user count: leave one user out).")
    n_estimators = param.Integer(default=100, bounds=(1, None), doc="Trees per camera forest trained on open.")
    operator_rule = param.Selector(default="largest", objects=["largest", "lowest_neck"],
                                   doc="Who the operator is (cellkit.core.people.operator).")
    threshold = param.Number(default=0.5, bounds=(0.0, 1.0), step=0.01, doc="Cameras above it are selected.")
    top_k = param.Integer(default=None, allow_None=True, bounds=(1, None), doc="Select at most this many cameras.")
    frame_index = param.Integer(default=0, bounds=(0, None), doc="Position in the clip (0 = first frame).")
    camera = param.String(default="", doc="The highlighted camera (outlined, and orange in 3-D).")
    fps = param.Number(default=5.0, bounds=(0.5, 30.0), doc="Playback speed, frames per second.")
    hotkeys = param.Boolean(default=True, doc="Arrow keys, space, n/p anywhere on the page step and play.")
    tile_width = param.Integer(default=0, bounds=(0, 1280), doc="Width of one view, px (0: 290 for landscape "
                               "views, 230 for portrait ones).")
    n_cols = param.Integer(default=0, bounds=(0, None), doc="Views per row (0: 3 landscape or 4 portrait views).")
    prefetch = param.Boolean(default=True, doc="Prepare the next frames' pictures in a background thread.")
    tile_route = param.Boolean(default=False, constant=True, doc="On a served page, the pictures at URLs of "
                               "cellkit.widgets.people.views.tile_route, whose patterns the server must have; the "
                               "browser then fetches the next frames' pictures ahead. False, or no server (a "
                               "notebook): in the messages.")
    min_confidence = param.Number(default=0.3, bounds=(0.0, 1.0), doc="Joints below it are not lifted to 3-D.")
    status = param.Selector(default="opening", objects=["opening", "training", "ready", "failed"], constant=True,
                            doc="Where the inspector stands: scores being computed, ready, or failed (message shown).")
    frame = param.Integer(default=0, constant=True, doc="Frame number shown (from the keypoint file names).")
    selected = param.Array(default=None, allow_None=True, constant=True, doc="Selected cameras (F, C) bool.")
    disagreements = param.List(default=[], constant=True, doc="Frame numbers where the selection and labels differ.")

    def __init__(self, **params):
        super().__init__(**params)
        s = self.session
        self._cameras = list(s.cameras)
        self._frames = list(s.frames)
        self.param.frame_index.bounds = (0, len(self._frames) - 1)
        if self.keypoints is None:
            self.keypoints = operator_keypoints(s.keypoints.people, self._cameras, self._frames, s.keypoints.schema,
                                                self.operator_rule)
        self._kp = np.asarray(self.keypoints, dtype=float)
        if self._kp.shape != (len(self._cameras), len(self._frames), 18, 3):
            raise ValueError(f"keypoints must be (C={len(self._cameras)}, F={len(self._frames)}, 18, 3), "
                             f"got {self._kp.shape}")
        self._labelled, self._has_label, self._users = s.labelled()
        if not self.tile_width:
            self.tile_width = 230 if self._portrait() else 290
        served = pn.state.curdoc is not None and pn.state.curdoc.session_context is not None  # (a notebook: not)
        self._tiles = TileMaker(s, self._kp, self.tile_width, route=self.tile_route and served)
        self._lifted: dict = {}
        cols = self._columns()
        self._views = InspectorTiles(on_pick=self._pick, tile_width=self.tile_width, n_cols=cols,
                                     width=cols * (self.tile_width + 6), margin=(0, 10))
        self._keys = KeyListener(keys=KEYS, margin=(0, 10))
        self._keys.param.watch(self._on_key, "presses")
        self._keys_slot = pn.Column(*([self._keys] if self.hotkeys else []), margin=0)  # no listener: no hotkeys
        self._player = pn.widgets.Player(start=0, end=max(len(self._frames) - 1, 1), value=0, loop_policy="loop",
                                         interval=int(1000 / self.fps), show_loop_controls=False, width=420,
                                         show_value=False, scale_buttons=0.8, css_classes=["ck-player"],
                                         visible_buttons=["slower", "reverse", "pause", "play", "faster"])
        self._player.param.watch(self._on_player, "value")
        self._threshold = pn.widgets.FloatSlider.from_param(self.param.threshold, width=220, name="threshold")
        self._bars = ProbabilityBars(cameras=self._cameras, plot_width=420, plot_height=190, margin=(0, 10))
        self._view3d = SkeletonView3D(cameras=list(s.camera_models or []), size=420)
        self._timeline: Timeline | None = None  # built with the scores (its rows depend on the labels)
        self._progress = pn.indicators.Progress(value=0, max=100, width=400, css_classes=["ck-views-progress"])
        self._note = pn.pane.Markdown("", css_classes=["ck-views-loading"])
        self._alert = pn.pane.Alert("", alert_type="danger", visible=False, css_classes=["ck-alert"])
        warnings = "".join(f"\n- {w}" for w in s.warnings[:6])
        self._warnings = pn.pane.Alert(f"Session notes:{warnings}", alert_type="warning", visible=bool(warnings),
                                       css_classes=["ck-views-warnings"])
        self._title = pn.pane.Markdown("", css_classes=["ck-title"], margin=(0, 10))
        self._layout = pn.Column(self._title, self._warnings, self._alert, self._note, self._progress,
                                 sizing_mode="stretch_width")
        self._controls = pn.Row(self._player, self._threshold, pn.Column(
            pn.pane.Markdown(HELP, css_classes=["ck-views-help"], width=520, margin=(0, 10),
                             styles={"font-size": "12px", "color": "#555"}), self._keys_slot))
        self._open()

    def __panel__(self):
        return self._layout

    # ---- scores: given, or computed on open ----
    def _open(self) -> None:
        if self.scores is not None:
            self._ready()
            return
        doc = pn.state.curdoc
        with param.edit_constant(self):
            self.status = "training"
        self._note.object = "Scoring the views…"
        if doc is None or doc.session_context is None:  # a notebook or a test: compute right away
            self._finish(*self._compute(self._progress_cb()))
            return
        from panel.io.state import set_curdoc

        def work() -> None:
            result = self._compute(self._progress_cb(doc))

            def finish() -> None:
                with set_curdoc(doc):
                    self._finish(*result)

            doc.add_next_tick_callback(finish)

        threading.Thread(target=work, daemon=True, name="cellkit-views-train").start()

    def _progress_cb(self, doc=None):
        def progress(done: int, total: int) -> None:
            def apply() -> None:
                self._progress.value = int(100 * done / max(total, 1))
                self._note.object = f"Training the view-selection forests… {done} / {total}"
            apply() if doc is None else doc.add_next_tick_callback(apply)
        return progress

    def _compute(self, progress) -> tuple[ViewScores | None, Exception | None]:
        try:
            users = [u or "?" for u in self._users]
            return score_views(self._kp, self._cameras, self._labelled, self._has_label, users, model=self.model,
                               n_folds=self.n_folds, n_estimators=self.n_estimators, progress=progress), None
        except Exception as exc:  # shown on the page; the app keeps working
            if not isinstance(exc, CellkitError):
                traceback.print_exc()
            return None, exc

    def _finish(self, scores: ViewScores | None, error: Exception | None) -> None:
        if error is not None:
            with param.edit_constant(self):
                self.status = "failed"
            self._alert.param.update(object=f"Cannot score the views: {error}", visible=True)
            self._note.object, self._progress.visible = "", False
            return
        self.scores = scores  # _ready follows

    @param.depends("scores", watch=True)
    def _ready(self) -> None:
        if self.scores is None:
            return
        if tuple(self.scores.cameras) != tuple(self._cameras):
            raise ValueError(f"scores are for cameras {self.scores.cameras}, the session has {tuple(self._cameras)}")
        s = self.session
        self._title.object = (f"### {s.root.name} · {len(self._cameras)} cameras · {len(self._frames)} frames · "
                              f"{int(self._has_label.sum())} labelled · p from {self.scores.source}")
        models = s.camera_models
        if models:
            step = max(1, len(self._frames) // 60)
            sample = triangulate_clip(models, self._kp[:, ::step], min_confidence=self.min_confidence).joints
            self._view3d.scene_points = sample.reshape(-1, 3)
        self._ndcg = self.scores.ndcg()
        with param.edit_constant(self):
            self.status = "ready"
        self._note.object, self._progress.visible = "", False
        labels = bool(self.scores.has_label.any())
        self._timeline = Timeline(self._cameras, len(self._frames), self._jump, labels=labels)
        self._layout.objects = [self._title, self._warnings, self._alert, self._controls,
                                pn.Row(self._views, pn.Column(self._bars, self._view3d)),
                                self._timeline.view]
        self._reselect()

    # ---- selection over the clip (threshold, top-k) and the frame shown ----
    @param.depends("threshold", "top_k", watch=True)
    def _reselect(self) -> None:
        if self.scores is None:
            return
        sel = self.scores.selected(self.threshold, self.top_k)
        disagree = self.scores.disagreements(self.threshold, self.top_k)
        with param.edit_constant(self):
            self.param.update(selected=sel, disagreements=[self._frames[i] for i in np.flatnonzero(disagree)])
        self._timeline.update(sel, self.scores.labelled, self.scores.has_label, disagree, self._ndcg)
        self._show()

    @param.depends("frame_index", "camera", watch=True)
    def _show(self) -> None:
        if self.scores is None or self.selected is None or self._timeline is None:
            return
        f, sc = self.frame_index, self.scores
        with param.edit_constant(self):
            self.frame = self._frames[f]
        sel, lab, has = self.selected[f], sc.labelled[f], bool(sc.has_label[f])
        names = np.array(self._cameras)
        with pn.io.hold():
            self._tiles.current_frame = f
            self._views.show([self._tile(c, f, sel[c], lab[c], has) for c in range(len(names))],
                             self._status_text(f, sel, lab, has), self._tiles.ahead_urls(f))
            self._views.camera = self.camera
            self._bars.show(sc.proba[f].tolist(), sel.tolist(), lab.tolist(), self.threshold,
                            f"p(camera) · threshold {self.threshold:.2f}" + (" · ▼ labelled" if sc.has_label.any() else ""))
            self._timeline.move(f)
            if self._player.value != f:
                self._player.value = f
            to_rig = dict(self.session.pairing.pairs) if self.session.pairing is not None else {}
            self._view3d.param.update(joints=self._lift(f, sel), selected=[to_rig.get(n, n) for n in names[sel]],
                                      camera=to_rig.get(self.camera, self.camera))
        if self.prefetch:  # the frames one may step to next: tiles and lifted skeleton ready before the key
            n = len(self._frames)
            ahead = partial(self._tiles.prefetch, next_frames(f),
                            also=lambda i: self._lift(i % n, self.selected[i % n]))
            doc = pn.state.curdoc
            if doc is not None and doc.session_context is not None:
                # after this step's changes have left: a worker holding the GIL would delay their sending
                doc.add_next_tick_callback(ahead)
            else:
                ahead()

    def _tile(self, c: int, f: int, sel: bool, lab: bool, has: bool) -> dict:
        state = ("both" if sel and lab else "extra" if sel else "missed" if lab else "none") if has \
            else ("chosen" if sel else "unlabelled")
        cam, p = self._cameras[c], float(self.scores.proba[f, c])
        marks = ("✓ selected" if sel else "not selected") + (" · labelled" if lab else "")
        conf = self._kp[c, f, :, 2]
        return dict(src=self._tiles.url(c, f), camera=cam, state=state, color=STATES[state],
                    label=f"{cam} · p {p:.2f} · {marks}",
                    title=f"{cam}: {int((conf > 0).sum())} of {len(conf)} joints, mean confidence {conf.mean():.2f}")

    def _lift(self, f: int, sel: np.ndarray) -> np.ndarray | None:
        models = self.session.camera_models
        if not models:
            return None
        key = (f, sel.tobytes())
        joints = self._lifted.get(key)  # also called from the prefetch thread: no check-then-read
        if joints is None:
            if len(self._lifted) > 512:
                self._lifted.clear()
            joints = triangulate_clip(models, self._kp[:, f:f + 1], sel[None],
                                      min_confidence=self.min_confidence).joints[0]
            self._lifted[key] = joints
        return joints

    def _status_text(self, f: int, sel, lab, has: bool) -> str:
        """The status line (HTML; every name from the session escaped)."""
        def names(mask) -> str:
            return html.escape(", ".join(c for c, s in zip(self._cameras, mask) if s) or "none")
        text = f"<b>frame {self.frame}</b> ({f + 1} of {len(self._frames)}) · selected <b>{names(sel)}</b>"
        if has:
            user, zone = (html.escape(str(v)) for v in self.session.labels[self.frame])
            verdict = ("agrees with the labels" if (sel == lab).all()
                       else "<b style='color:#d01c1c'>disagrees</b> with the labels")
            text += f" · labelled {names(lab)} (user {user}, zone {zone}) · nDCG {self._ndcg[f]:.3f} · {verdict}"
        elif self.scores.has_label.any():
            text += " · no label"
        if not self.scores.has_label.any():
            return text + " · the session has no labels (labels.csv and zones.json)"
        n = len(self.disagreements)
        return text + f" · {n} of {int(self.scores.has_label.sum())} labelled frames disagree"

    @property
    def status_text(self) -> str:
        """The status line as plain text (what the page shows above the views)."""
        import re

        return html.unescape(re.sub(r"<[^>]+>", "", self._views.status))

    # ---- moving around ----
    def step(self, n: int = 1) -> None:
        """Move ``n`` frames (wraps round)."""
        self.frame_index = (self.frame_index + n) % len(self._frames)

    def jump_to_frame(self, frame: int) -> None:
        """Show frame number ``frame`` (the nearest one the session has)."""
        self.frame_index = int(np.argmin(np.abs(np.array(self._frames) - int(frame))))

    def step_disagreement(self, n: int = 1) -> None:
        """Go to the next (``n`` > 0) or previous disagreeing frame (wraps round); nothing if there is none."""
        idx = [self._frames.index(fr) for fr in self.disagreements]
        if not idx:
            return
        later = [i for i in idx if i > self.frame_index] if n > 0 else [i for i in idx if i < self.frame_index][::-1]
        self.frame_index = later[0] if later else (idx[0] if n > 0 else idx[-1])

    def play(self, on: bool = True) -> None:
        """Start (or stop) playback at ``fps``."""
        self._player.direction = 1 if on else 0

    @property
    def playing(self) -> bool:
        return self._player.direction != 0

    def _on_player(self, event) -> None:
        # The server's pause is final: a playback step the browser sent before the pause reached it is
        # dropped (and the player put back). Stepping by hand goes through keys and the timeline, so the
        # player, which shows no step buttons, moves frames only while playing.
        if not self.playing and int(event.new) != self.frame_index:
            self._player.value = self.frame_index
            return
        self.frame_index = int(event.new)

    def timeline_marks(self) -> list[int]:
        """Frame numbers the timeline marks as disagreeing, read back from what it draws."""
        return [self._frames[i] for i in self._timeline.marked()]

    def tile_image(self, camera: str) -> np.ndarray:
        """The picture shown for ``camera`` at the current frame (RGB, before JPEG encoding)."""
        return self._tiles.picture(self._cameras.index(camera), self.frame_index)

    def tile_scale(self, camera: str) -> float:
        """Tile px per image px of ``camera``'s tile."""
        return self.tile_width / self.session.image_sizes[camera][0]

    def lifted_joints(self) -> np.ndarray | None:
        """3-D joints (18, 3) mm shown for the current frame (NaN where not lifted); None without a calibration."""
        return None if self.selected is None else self._lift(self.frame_index, self.selected[self.frame_index])

    def _jump(self, index: int) -> None:
        self.frame_index = int(index)

    def _pick(self, camera: str) -> None:
        self.camera = "" if camera == self.camera else camera

    def _on_key(self, event=None) -> None:
        keys = self._keys
        key, big = keys.key, 10 if "shift" in keys.modifiers else 1
        if key in ("ArrowRight", "ArrowLeft"):
            self.step(big if key == "ArrowRight" else -big)
            done = f"{'→' if key == 'ArrowRight' else '←'}{' ×10' if big > 1 else ''}: frame {self.frame}"
        elif key in ("ArrowUp", "ArrowDown"):
            self.threshold = float(np.clip(round(self.threshold + (0.05 if key == "ArrowUp" else -0.05), 2), 0, 1))
            done = f"threshold {self.threshold:.2f}"
        elif key in ("Home", "End"):
            self.frame_index = 0 if key == "Home" else len(self._frames) - 1
            done = f"{'first' if key == 'Home' else 'last'} frame: {self.frame}"
        elif key == " ":
            self.play(not self.playing)
            done = "playing" if self.playing else "paused"
        elif key in ("n", "p"):
            self.step_disagreement(1 if key == "n" else -1)
            done = f"{'next' if key == 'n' else 'previous'} disagreement: frame {self.frame}"
        else:
            done = ""
        keys.acknowledge(keys.seq, done)

    @param.depends("hotkeys", watch=True)
    def _sync_hotkeys(self) -> None:
        self._keys_slot.objects = [self._keys] if self.hotkeys else []

    @param.depends("fps", watch=True)
    def _sync_fps(self) -> None:
        self._player.interval = int(1000 / self.fps)

    def _portrait(self) -> bool:
        w, h = next(iter(self.session.image_sizes.values()), (4, 3))
        return h > w

    def _columns(self) -> int:
        return self.n_cols or min(len(self._cameras), 4 if self._portrait() else 3)
