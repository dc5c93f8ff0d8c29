"""AgreementReport: how far the annotators agree (Cohen's kappa for two, Fleiss' for more; per zone), the
confusion matrix of two of them, and the labels CSV for ``cellkit views train``."""

from __future__ import annotations

import html
import io

import numpy as np
import panel as pn
import param
from panel.viewable import Viewer

from cellkit.core.errors import CellkitError
from cellkit.core.people.labeling.agreement import agreement, cohen_kappa, confusion_matrix, ratings_table
from cellkit.io.people.zone_labels import export_rows, labels_csv, write_labels_csv
from cellkit.widgets.people.zones._zone_tiles import zone_hex

CONSENSUS = "consensus of all annotators"
EXPORT_NAME = "zone_labels.csv"


def _num(value: float, digits: int = 3) -> str:
    return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


class AgreementReport(Viewer):
    """Agreement between annotators over the frames at least two of them labelled, and the export.

    Overall: Cohen's kappa with two annotators, Fleiss' kappa with more, and the observed agreement; per
    zone: the kappa of "this zone or another" and the specific agreement; the confusion matrix of the two
    annotators picked; pairwise Cohen's kappa. The export is ``frame,user,zone,annotator`` (see
    `cellkit.io.people.zone_labels`), downloaded or written into the session as ``zone_labels.csv``.
    """

    store = param.Parameter(doc="The cellkit.io.people.label_store.LabelStore the labels come from.")
    session = param.Parameter(doc="The cellkit.io.people.zone_session.ZoneSession (who was recorded in each frame).")
    zones = param.List(default=[], doc="Zone names, in key order.")
    labels = param.Dict(default={}, doc="Every label {(frame, annotator): zone}; `refresh` re-reads the store.")

    def __init__(self, **params):
        self._a = pn.widgets.Select(label="Annotator A", options=[], width=160)
        self._b = pn.widgets.Select(label="Annotator B", options=[], width=160)
        self._summary = pn.pane.HTML("", css_classes=["ck-agreement"], sizing_mode="stretch_width")
        self._per_zone = pn.pane.HTML("", css_classes=["ck-per-zone"])
        self._confusion = pn.pane.HTML("", css_classes=["ck-confusion"])
        self._pairs = pn.pane.HTML("", css_classes=["ck-pairs"])
        self._export_who = pn.widgets.Select(label="Export", options=[CONSENSUS], width=230)
        self._download = pn.widgets.FileDownload(callback=self._csv_file, filename=EXPORT_NAME, label="Download CSV",
                                                 color="primary", width=160, css_classes=["ck-download"])
        self._write = pn.widgets.Button(label=f"Write SESSION/{EXPORT_NAME}", width=230)
        self._export_note = pn.pane.HTML("", css_classes=["ck-export-note"])
        super().__init__(**params)
        self._write.on_click(lambda e: self.write_export())
        for w in (self._a, self._b):
            w.param.watch(lambda e: self._show(), "value")
        self._layout = pn.Column(
            self._summary,
            pn.Row(pn.Column(pn.pane.HTML("<b>Per zone</b>"), self._per_zone),
                   pn.Column(pn.Row(self._a, self._b), self._confusion), pn.Column(pn.pane.HTML("<b>Pairs</b>"),
                                                                                    self._pairs)),
            pn.pane.HTML("<b>Labels for <code>cellkit views train --labels</code></b> "
                         "<span style='color:#555'>(columns frame,user,zone,annotator; one row per frame)</span>"),
            pn.Row(self._export_who, pn.Column(pn.Spacer(height=18), pn.Row(self._download, self._write))),
            self._export_note, sizing_mode="stretch_width")
        if not self.labels and self.store is not None:
            self.refresh()
        else:
            self._show()

    def __panel__(self):
        return self._layout

    def refresh(self) -> None:
        """Re-read every label from the store."""
        self.labels = self.store.labels()

    # ---- export ----
    def export(self) -> tuple[str, int, int]:
        """(CSV text, rows, frames left out as ties) of the chosen export."""
        who = None if self._export_who.value == CONSENSUS else self._export_who.value
        rows, ties = export_rows(self.labels, list(self.zones), self.session.user, annotator=who)
        return labels_csv(rows), len(rows), ties

    def _csv_file(self):
        text, n, ties = self.export()
        self._export_note.object = html.escape(f"downloaded {n} rows" + (f"; {ties} tied frames left out" if ties else ""))
        return io.StringIO(text)

    def write_export(self) -> bool:
        """Write the chosen export to SESSION/zone_labels.csv."""
        who = None if self._export_who.value == CONSENSUS else self._export_who.value
        rows, ties = export_rows(self.labels, list(self.zones), self.session.user, annotator=who)
        try:
            path = write_labels_csv(self.session.root / EXPORT_NAME, rows)
        except (CellkitError, OSError) as exc:
            self._export_note.object = f"<span style='color:#c62828'>not written: {html.escape(str(exc))}</span>"
            return False
        self._export_note.object = html.escape(f"wrote {len(rows)} rows to {path}"
                                               + (f"; {ties} tied frames left out" if ties else ""))
        return True

    # ---- drawing ----
    @param.depends("labels", "zones", watch=True)
    def _show(self) -> None:
        zones = list(self.zones)
        frames, raters, table = ratings_table(self.labels, zones)
        for w, pick in ((self._a, 0), (self._b, 1)):
            value = w.value if w.value in raters else (raters[pick] if len(raters) > pick else None)
            w.param.update(options=raters, value=value)
        self._export_who.options = [CONSENSUS, *raters]
        esc = html.escape
        if len(raters) < 2:
            self._summary.object = ("<div class='ck-summary' style='font-size:15px'>Agreement needs two annotators on the same frames: "
                                    f"{len(raters)} annotator(s) so far. Ask for overlap (labels per frame ≥ 2) "
                                    "to hand frames to more than one annotator.</div>")
            self._per_zone.object = self._confusion.object = self._pairs.object = ""
            self._a.visible = self._b.visible = False
            return
        self._a.visible = self._b.visible = True
        result = agreement(table, len(zones))
        name = "Cohen's kappa" if result.method == "cohen" else "Fleiss' kappa"
        self._summary.object = (
            f"<div class='ck-summary' style='font-size:15px'><b>{name}: <span class='ck-kappa'>{_num(result.kappa)}</span></b> · "
            f"observed agreement {_num(result.observed)} · {result.n_items} frames labelled by at least two of "
            f"{len(raters)} annotators ({esc(', '.join(raters))})</div>")
        both = (table >= 0).sum(axis=1) >= 2
        used = np.array([(table[both] == k).sum() for k in range(len(zones))])
        rows = "".join(
            f"<tr><td style='color:{zone_hex(k)};font-weight:bold'>{esc(z)}</td><td>{_num(result.category_kappa[k])}"
            f"</td><td>{_num(result.category_agreement[k])}</td><td>{used[k]}</td></tr>" for k, z in enumerate(zones))
        self._per_zone.object = (_TABLE + "<tr><th>zone</th><th>kappa</th><th>agreement</th><th>labels</th></tr>"
                                 + rows + "</table>")
        self._show_confusion(zones, raters, table)
        pairs = []
        for i, a in enumerate(raters):
            for b in raters[i + 1:]:
                m = confusion_matrix(table[:, raters.index(a)], table[:, raters.index(b)], len(zones))
                pairs.append(f"<tr><td>{esc(a)}</td><td>{esc(b)}</td><td>{_num(cohen_kappa(m))}</td>"
                             f"<td>{int(m.sum())}</td></tr>")
        self._pairs.object = (_TABLE + "<tr><th>A</th><th>B</th><th>Cohen's κ</th><th>frames</th></tr>"
                              + "".join(pairs) + "</table>")

    def _show_confusion(self, zones, raters, table) -> None:
        esc = html.escape
        a, b = self._a.value, self._b.value
        if a is None or b is None or a == b:
            self._confusion.object = "<i>pick two different annotators</i>"
            return
        m = confusion_matrix(table[:, raters.index(a)], table[:, raters.index(b)], len(zones))
        head = "".join(f"<th>{esc(z)}</th>" for z in zones)
        body = "".join(
            f"<tr><th>{esc(z)}</th>" + "".join(
                f"<td style='background:{'#d7f0dd' if i == j and m[i, j] else ('#fbe3e3' if m[i, j] else 'white')}'>"
                f"{m[i, j]}</td>" for j in range(len(zones))) + "</tr>" for i, z in enumerate(zones))
        self._confusion.object = (f"<div><b>{esc(a)}</b> (rows) vs <b>{esc(b)}</b> (columns): "
                                  f"κ = {_num(cohen_kappa(m))} over {int(m.sum())} frames</div>"
                                  + _TABLE + f"<tr><th></th>{head}</tr>{body}</table>")


_TABLE = ("<style>.ck-table td, .ck-table th {border: 1px solid #c8ccd2; padding: 3px 8px; text-align: center}"
          "</style><table class='ck-table' style='border-collapse:collapse;font-size:13px'>")
