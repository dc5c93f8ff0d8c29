"""`cellkit serve views`: arguments, defaults, and clear errors before anything is served."""

from __future__ import annotations

import pytest

from cellkit.cli import build_parser, main
from cellkit.cli.serve import serve_options


def _args(*argv):
    return build_parser("serve").parse_args(["serve", "views", *argv])


def test_defaults_bind_to_loopback_and_train_held_out_forests():
    args = _args("SESSION")
    assert (args.model, args.calibration, args.folds, args.trees) == (None, None, 3, 100)
    opts = serve_options(args)
    assert opts["address"] == "127.0.0.1" and opts["port"] == 5006 and "127.0.0.1:5006" in opts["websocket_origin"]


def test_options_pass_through():
    args = _args("S", "--model", "m.skops", "--calibration", "Calib.toml", "--folds", "0", "--trees", "20",
                 "--port", "7001", "--address", "0.0.0.0", "--basic-auth", "users.json")
    assert (args.model, args.calibration, args.folds, args.trees) == ("m.skops", "Calib.toml", 0, 20)
    opts = serve_options(args)
    assert opts["port"] == 7001 and opts["address"] == "0.0.0.0" and opts["basic_auth"] == "users.json"


@pytest.mark.parametrize("extra, message", [((), "people session folder does not exist"),
                                            (("--model", "{tmp}/none.skops"), "model file does not exist"),
                                            (("--folds", "1"), "--folds must be 0 or at least 2")])
def test_bad_arguments_are_errors_naming_them(tmp_path, capsys, extra, message):
    session = tmp_path / ("nope" if not extra else "")
    argv = ["serve", "views", str(session), *(e.format(tmp=tmp_path) for e in extra)]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
