"""Zones and labels app: ``panel serve apps/zones.py --args SESSION [--db URL] [--coordinator NAME ...]`` (or
``cellkit serve zones SESSION``); ``?annotator=NAME`` opens the page as that annotator when the server has no
login."""

import sys

from cellkit.widgets.people.zones.zones_page import zones_app

args = sys.argv[1:]
db = args[args.index("--db") + 1] if "--db" in args[:-1] else None
coordinators = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--coordinator"]
zones_app(args[0] if args else ".", db, coordinators=coordinators).servable(title="cellkit · zones and labels")
