"""``cellkit serve ...``: the browser apps, served with Panel (bound to 127.0.0.1 unless told otherwise)."""

from __future__ import annotations

import argparse
from pathlib import Path

from cellkit.core.errors import InputError

# Panel's own authentication options, passed through unchanged.
AUTH_OPTIONS = ("basic_auth", "cookie_secret", "oauth_provider", "oauth_key", "oauth_secret",
                "oauth_redirect_uri", "oauth_encryption_key")


def register(subparsers) -> None:
    serve = subparsers.add_parser("serve", help="serve a browser app")
    apps = serve.add_subparsers(dest="app", required=True)
    cal = apps.add_parser("calibrate", help="review, fix and recalibrate a session in the browser")
    cal.add_argument("session", help="the session folder")
    cal.add_argument("--port", type=int, default=5006)
    cal.add_argument("--address", default="127.0.0.1", help="interface to bind (default 127.0.0.1: this machine only)")
    cal.add_argument("--show", action="store_true", help="open a browser tab")
    cal.add_argument("--allow-websocket-origin", action="append", default=None, metavar="HOST[:PORT]",
                     help="extra origins allowed to connect (default: the address and port served)")
    cal.add_argument("--no-3d", action="store_true", help="leave out the 3-D rig view (pages load faster without vtk.js)")
    cal.add_argument("--liveness", action="store_true", help="answer GET /liveness (for health checks)")
    for name in AUTH_OPTIONS:
        cal.add_argument("--" + name.replace("_", "-"), dest=name, default=None, help=argparse.SUPPRESS
                         if name.startswith("oauth_") and name != "oauth_provider" else f"passed to Panel ({name})")
    cal.set_defaults(func=run_serve_calibrate)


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
    root = Path(args.session)
    if not root.is_dir():
        raise InputError(f"{root}: the session folder does not exist")
    import panel as pn

    from cellkit.widgets.review_page import calibrate_app, warm_review

    # vtk.js is registered for the whole process, but each page names its own extensions: only the
    # rig page (?view=rig) loads it, so the review page stays light.
    pn.extension(*(() if args.no_3d else ("vtk",)))
    warm_review(root)  # detection (or its cache) starts now, not when the first browser connects
    print(f"serving {root} at http://{args.address}:{args.port}/ (Ctrl+C to stop)", flush=True)
    pn.serve(lambda: calibrate_app(root, rig_3d=not args.no_3d), **serve_options(args), threaded=False)
    return 0
