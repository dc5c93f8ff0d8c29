"""The zone rows of the label store (`LabelStore` inherits them): read, import once, save or rename, delete."""

from __future__ import annotations

import time

from sqlalchemy import delete, func, insert, select, update

from cellkit.core.errors import InputError
from cellkit.core.people.labeling.zones import Zone
from cellkit.io.people._label_schema import EVENTS, LABELS, ZONES, zone_from, zone_row


class ZoneRows:
    """Zone methods of `LabelStore`; they use its transactions (``_read``, ``_write``), session filter
    (``_s``) and settings."""

    def zones(self) -> list[Zone]:
        """Every zone of the session, in the order the rows were made."""
        with self._read() as con:
            rows = con.execute(select(ZONES).where(self._s(ZONES)).order_by(ZONES.c.id)).all()
        return [zone_from(r) for r in rows]

    def zones_initialised(self) -> bool:
        """Whether zones were ever stored or imported for this session (an empty list may be on purpose)."""
        return self.setting("zones_initialised") == "1"

    def import_zones(self, zones: list[Zone]) -> bool:
        """Store ``zones`` unless the session's zones were initialised before; True when they were stored."""
        with self._write() as con:
            if self._setting(con, "zones_initialised") == "1":
                return False
            for zone in zones:
                con.execute(insert(ZONES).values(session=self.session, time=time.time(), **zone_row(zone)))
            self._put_setting(con, "zones_initialised", "1")
        return True

    def save_zone(self, zone: Zone, old_name: str | None = None) -> None:
        """Create or update a zone; with ``old_name`` rename that zone (its labels follow).

        Raises
        ------
        InputError
            A rename onto a name another zone has, or ``old_name`` not a zone.
        """
        old_name = zone.name if old_name is None else old_name
        with self._write() as con:
            self._put_setting(con, "zones_initialised", "1")
            names = set(con.execute(select(ZONES.c.name).where(self._s(ZONES))).scalars())
            if old_name != zone.name:
                if old_name not in names:
                    raise InputError(f"there is no zone {old_name!r} to rename")
                if zone.name in names:
                    raise InputError(f"a zone named {zone.name!r} exists already")
                for table, col in ((LABELS, "zone"), (EVENTS, "zone"), (EVENTS, "previous")):
                    con.execute(update(table).where(self._s(table), table.c[col] == old_name)
                                .values({col: zone.name}))
            values = dict(time=time.time(), **zone_row(zone))
            if old_name in names:
                con.execute(update(ZONES).where(self._s(ZONES), ZONES.c.name == old_name).values(**values))
            else:
                con.execute(insert(ZONES).values(session=self.session, **values))

    def delete_zone(self, name: str) -> None:
        """Delete a zone nobody's labels use.

        Raises
        ------
        InputError
            Labels use the zone (the message says how many).
        """
        with self._write() as con:
            used = con.execute(select(func.count()).select_from(LABELS)
                               .where(self._s(LABELS), LABELS.c.zone == name)).scalar_one()
            if used:
                raise InputError(f"zone {name!r} is the label of {used} frame(s): relabel them first")
            con.execute(delete(ZONES).where(self._s(ZONES), ZONES.c.name == name))
