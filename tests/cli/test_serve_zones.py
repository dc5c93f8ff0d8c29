"""`cellkit serve zones`: arguments and defaults, and errors before anything is served."""

from __future__ import annotations

from cellkit.cli import build_parser, main
from cellkit.cli.serve import serve_options


def _args(*argv):
    return build_parser("serve").parse_args(["serve", "zones", *argv])


def test_binds_to_loopback_with_the_session_s_own_store_by_default():
    args = _args("SESSION")
    opts = serve_options(args)
    assert args.db is None and opts["address"] == "127.0.0.1" and opts["port"] == 5006
    assert "127.0.0.1:5006" in opts["websocket_origin"]
    args = _args("S", "--db", "postgresql://team@db:5432/labels", "--port", "7001", "--address", "0.0.0.0")
    assert args.db == "postgresql://team@db:5432/labels" and serve_options(args)["address"] == "0.0.0.0"


def test_a_missing_session_or_an_unusable_database_is_an_error(tmp_path, capsys):
    assert main(["serve", "zones", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err
    (tmp_path / "cell" / "KP" / "cam1").mkdir(parents=True)
    (tmp_path / "cell" / "KP" / "cam1" / "000001.json").write_text('{"people": []}')
    assert main(["serve", "zones", str(tmp_path / "cell"), "--db", "mysql://x@y/z"]) == 2
    assert "SQLite or PostgreSQL" in capsys.readouterr().err


def test_coordinators_are_named_on_the_command_line(tmp_path, capsys):
    assert _args("S").coordinator == []
    assert _args("S", "--coordinator", "cat", "--coordinator", "Dan K").coordinator == ["cat", "Dan K"]
    (tmp_path / "cell" / "KP" / "cam1").mkdir(parents=True)
    (tmp_path / "cell" / "KP" / "cam1" / "000001.json").write_text('{"people": []}')
    assert main(["serve", "zones", str(tmp_path / "cell"), "--coordinator", "=cmd"]) == 2
    assert "coordinator name starts with '='" in capsys.readouterr().err
