"""Zones and labels app: ``panel serve apps/zones.py --args SESSION [--db URL]`` (or ``cellkit serve zones SESSION``);
``?annotator=NAME`` opens the page as that annotator."""

import sys

from cellkit.widgets.people.zones.zones_page import zones_app

args = sys.argv[1:]
db = args[args.index("--db") + 1] if "--db" in args[:-1] else None
zones_app(args[0] if args else ".", db).servable(title="cellkit · zones and labels")
