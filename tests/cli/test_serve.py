"""`cellkit serve calibrate`: arguments, defaults and pass-through of Panel's auth options."""

from __future__ import annotations

from cellkit.cli import build_parser, main
from cellkit.cli.serve import serve_options


def _args(*argv):
    return build_parser("serve").parse_args(["serve", "calibrate", *argv])


def test_binds_to_loopback_on_5006_by_default():
    opts = serve_options(_args("SESSION"))
    assert opts["address"] == "127.0.0.1" and opts["port"] == 5006 and opts["show"] is False
    assert "127.0.0.1:5006" in opts["websocket_origin"] and "localhost:5006" in opts["websocket_origin"]
    assert "basic_auth" not in opts and "cookie_secret" not in opts


def test_address_port_and_auth_options_pass_through():
    args = _args("S", "--port", "7000", "--address", "0.0.0.0", "--basic-auth", "users.json",
                 "--cookie-secret", "s3cret", "--allow-websocket-origin", "cell.local:7000", "--show")
    opts = serve_options(args)
    assert opts["address"] == "0.0.0.0" and opts["port"] == 7000 and opts["show"] is True
    assert opts["basic_auth"] == "users.json" and opts["cookie_secret"] == "s3cret"
    assert opts["websocket_origin"] == ["cell.local:7000", "0.0.0.0:7000"]


def test_a_missing_session_folder_is_an_error_naming_it(tmp_path, capsys):
    missing = tmp_path / "nope"
    assert main(["serve", "calibrate", str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err
