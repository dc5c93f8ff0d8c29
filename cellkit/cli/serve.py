"""``cellkit serve ...``: the browser apps, served with Panel (bound to 127.0.0.1 unless told otherwise)."""

from __future__ import annotations

import argparse
import errno
import socket
import sys
from pathlib import Path

from cellkit.core.errors import CellkitError, InputError

# Panel's own authentication options, passed through unchanged.
AUTH_OPTIONS = ("basic_auth", "cookie_secret", "oauth_provider", "oauth_key", "oauth_secret",
                "oauth_redirect_uri", "oauth_encryption_key")


def register(subparsers) -> None:
    serve = subparsers.add_parser("serve", help="serve a browser app")
    apps = serve.add_subparsers(dest="app", required=True)
    cal = apps.add_parser("calibrate", help="review, fix and recalibrate a session in the browser")
    cal.add_argument("session", help="the session folder")
    _add_server_options(cal)
    cal.add_argument("--no-3d", action="store_true", help="leave out the 3-D rig view (pages load faster without vtk.js)")
    cal.set_defaults(func=run_serve_calibrate)
    _register_views(apps)
    _register_zones(apps)


def _add_server_options(parser) -> None:
    """Where and how an app is served: the options every ``cellkit serve`` app shares."""
    parser.add_argument("--port", type=int, default=5006, help="port to serve on (default 5006)")
    parser.add_argument("--address", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    parser.add_argument("--show", action="store_true", help="open a browser tab")
    parser.add_argument("--allow-websocket-origin", action="append", default=None, metavar="HOST[:PORT]",
                        help="extra origins allowed to connect (default: the address and port served)")
    parser.add_argument("--liveness", action="store_true", help="answer GET /liveness (for health checks)")
    for name in AUTH_OPTIONS:
        parser.add_argument("--" + name.replace("_", "-"), dest=name, default=None, help=argparse.SUPPRESS
                            if name.startswith("oauth_") and name != "oauth_provider" else f"passed to Panel ({name})")


def require_free_port(address: str, port: int) -> None:
    """A one-line `InputError` before any work when ``port`` cannot be served on ``address`` (another server
    holds it, or the address is not this machine's), instead of Tornado's traceback after it."""
    with socket.socket(socket.AF_INET6 if ":" in address else socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Tornado binds: a closing socket is no conflict
        try:
            probe.bind((address, port))
        except OSError as exc:
            busy = exc.errno == errno.EADDRINUSE
            raise InputError(f"cannot serve at {address}:{port}: " + (
                "the port is in use (another cellkit serve or demo?); choose another with --port" if busy else
                f"{exc.strerror or exc} (--address must be an interface of this machine)")) from None


def serve_options(args) -> dict:
    """Keyword arguments for ``panel.serve`` from the parsed command line."""
    origins = list(args.allow_websocket_origin or [])
    hosts = {args.address, "localhost", "127.0.0.1"} if args.address in ("127.0.0.1", "localhost") else {args.address}
    origins += [f"{h}:{args.port}" for h in sorted(hosts)]
    options = dict(port=args.port, address=args.address, show=args.show, websocket_origin=origins,
                   title="cellkit · calibration review", liveness=args.liveness)
    options.update({k: getattr(args, k) for k in AUTH_OPTIONS if getattr(args, k) is not None})
    return options


def run_serve_calibrate(args) -> int:
    require_free_port(args.address, args.port)
    root = Path(args.session)
    if not root.is_dir():
        raise InputError(f"{root}: the session folder does not exist")
    _print_session_warnings(root)
    import panel as pn

    from cellkit.widgets.calib.review_page import calibrate_app, warm_review

    # vtk.js is registered for the whole process, but each page names its own extensions: only the
    # rig page (?view=rig) loads it, so the review page stays light.
    pn.extension(*(() if args.no_3d else ("vtk",)))
    warm_review(root)  # detection (or its cache) starts now, not when the first browser connects
    print(f"serving {root} at http://{args.address}:{args.port}/ (Ctrl+C to stop)", flush=True)
    pn.serve(lambda: calibrate_app(root, rig_3d=not args.no_3d), **serve_options(args), threaded=False)
    return 0


def _print_session_warnings(root: Path) -> None:
    """What the session reader skipped (links outside the session, stray files), as ``cellkit detect``
    prints it; an unreadable session is left for the page to explain."""
    from cellkit.io.calib.session import read_session

    try:
        session = read_session(root)
    except CellkitError:
        return
    for warning in session.warnings:
        print(f"warning: {warning}", file=sys.stderr)


def _register_views(apps) -> None:
    """``cellkit serve views SESSION``: per-frame view selection of a people session in the browser."""
    vw = apps.add_parser("views", help="inspect per-frame camera view selection of a people session in the browser")
    vw.add_argument("session", help="the people session folder (KP/<camera>/<frame>.json, ...)")
    vw.add_argument("--model", default=None, help="a model from `cellkit views train` (default: forests trained on "
                    "the session's labels, each user's frames held out)")
    vw.add_argument("--calibration", default=None, help="calibration file to use instead of the session's own "
                    "(cellkit JSON, Pose2Sim .toml or Qualisys .qca.txt)")
    vw.add_argument("--folds", type=int, default=3, help="folds of users for the forests trained on open "
                    "(default 3; 0: one forest on every labelled frame, which scores its own training frames)")
    vw.add_argument("--trees", type=int, default=100, help="trees per camera forest (default 100)")
    _add_server_options(vw)
    vw.set_defaults(func=run_serve_views)


def run_serve_views(args) -> int:
    require_free_port(args.address, args.port)
    root = Path(args.session)
    if not root.is_dir():
        raise InputError(f"{root}: the people session folder does not exist")
    for value, what in ((args.model, "model"), (args.calibration, "calibration")):
        if value is not None and not Path(value).is_file():
            raise InputError(f"{value}: the {what} file does not exist")
    if args.folds < 0 or args.folds == 1 or args.trees < 1:
        raise InputError(f"--folds must be 0 or at least 2 (got {args.folds}) and --trees at least 1 "
                         f"(got {args.trees})")
    import panel as pn

    from cellkit.widgets.people.views.tile_route import tile_patterns
    from cellkit.widgets.people.views.views_page import ViewsOptions, views_app, views_job

    pn.extension()
    views_job(ViewsOptions(str(root), args.model, args.calibration, args.folds, args.trees))  # starts now
    print(f"serving {root} at http://{args.address}:{args.port}/ (Ctrl+C to stop)", flush=True)

    def app():
        return views_app(root, model=args.model, calibration=args.calibration, n_folds=args.folds,
                         n_estimators=args.trees, tile_route=True)

    pn.serve(app, **{**serve_options(args), "title": "cellkit · view selection"}, extra_patterns=tile_patterns(),
             threaded=False)
    return 0


def _register_zones(apps) -> None:
    """``cellkit serve zones SESSION``: draw zones, label the operator's zone per frame, check agreement."""
    zn = apps.add_parser("zones", help="draw zones and label the operator's zone frame by frame (several annotators)")
    zn.add_argument("session", help="the people session folder (KP/<camera>/<frame>.json, images, calibration, zones.json)")
    zn.add_argument("--db", default=None, metavar="URL", help="label store database (default: SQLite in "
                    "SESSION/.cellkit/labels.db; a team: postgresql://user@host:port/dbname)")
    zn.add_argument("--coordinator", action="append", default=[], metavar="NAME",
                    help="the annotator (login or typed name) who may change 'Labels per frame'; repeat for more "
                    "(default: nobody can change it in the app)")
    _add_server_options(zn)
    zn.set_defaults(func=run_serve_zones)


def run_serve_zones(args) -> int:
    require_free_port(args.address, args.port)
    root = Path(args.session)
    if not root.is_dir():
        raise InputError(f"{root}: the people session folder does not exist")
    import panel as pn

    from cellkit.widgets.people.zones.zones_page import open_zones, zones_app

    from cellkit.core.people.labeling.zones import clean_name

    coordinators = [clean_name(name, "coordinator name") for name in args.coordinator]
    pn.extension()
    session, store = open_zones(root, args.db)  # a bad session or database fails here, not on the page
    for problem in session.problems:
        print(f"warning: {problem}", file=sys.stderr)
    options = {**serve_options(args), "title": "cellkit · zones and labels"}
    if (args.basic_auth or args.oauth_provider) and not options.get("cookie_secret"):
        import secrets

        options["cookie_secret"] = secrets.token_urlsafe(32)  # the login (the annotator's name) needs one
        print("note: no --cookie-secret given: logins last until this server stops (give one to keep them "
              "across restarts)", file=sys.stderr)
    who = f"; 'Labels per frame' set by {', '.join(coordinators)}" if coordinators else ""
    print(f"serving {root} (labels in {store.url}{who}) at http://{args.address}:{args.port}/ (Ctrl+C to stop)",
          flush=True)
    pn.serve(lambda: zones_app(root, args.db, coordinators=coordinators), **options, threaded=False)
    return 0
