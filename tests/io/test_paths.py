"""`refuse_outside`: the one rule for links in a session folder."""

from __future__ import annotations

from cellkit.io.paths import refuse_outside


def _session(tmp_path):
    root = tmp_path / "session"
    (root / "cam1").mkdir(parents=True)
    (root / "cam1" / "1000.png").write_bytes(b"inside")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "2000.png").write_bytes(b"outside")
    return root, elsewhere


def test_plain_files_links_inside_and_missing_files_may_be_read(tmp_path):
    root, _ = _session(tmp_path)
    (root / "cam1" / "1500.png").symlink_to("1000.png")
    (root / "cam2").symlink_to(root / "cam1", target_is_directory=True)
    assert refuse_outside(root / "cam1" / "1000.png", root) is None
    assert refuse_outside(root / "cam1" / "1500.png", root) is None
    assert refuse_outside(root / "cam2" / "1500.png", root) is None
    assert refuse_outside(root / "cellkit.toml", root) is None  # absent: the caller's business


def test_a_link_outside_is_named_with_its_target(tmp_path):
    root, elsewhere = _session(tmp_path)
    link = root / "cam1" / "2000.png"
    link.symlink_to(elsewhere / "2000.png")
    why = refuse_outside(link, root)
    assert why.startswith(f"{link}: not read") and str(elsewhere / "2000.png") in why and "outside" in why


def test_a_linked_folder_outside_names_the_folder_not_the_file(tmp_path):
    root, elsewhere = _session(tmp_path)
    (root / "cam3").symlink_to(elsewhere, target_is_directory=True)
    why = refuse_outside(root / "cam3" / "2000.png", root)
    assert why.startswith(f"{root / 'cam3'}: not read") and str(elsewhere) in why


def test_broken_links_dot_dot_and_link_loops_are_refused(tmp_path):
    root, elsewhere = _session(tmp_path)
    broken = root / "cam1" / "3000.png"
    broken.symlink_to(tmp_path / "gone.png")
    assert refuse_outside(broken, root) == f"{broken}: not read (a broken link to {tmp_path / 'gone.png'})"
    assert "not inside the session folder" in refuse_outside(root / ".." / "elsewhere" / "2000.png", root)
    loop = root / "cam1" / "4000.png"
    loop.symlink_to("4000.png")
    assert "broken link" in refuse_outside(loop, root)


def test_a_session_folder_that_is_itself_a_link_is_judged_where_it_lies(tmp_path):
    root, elsewhere = _session(tmp_path)
    alias = tmp_path / "alias"
    alias.symlink_to(root, target_is_directory=True)
    assert refuse_outside(alias / "cam1" / "1000.png", alias) is None
    (root / "cam1" / "2000.png").symlink_to(elsewhere / "2000.png")
    assert refuse_outside(alias / "cam1" / "2000.png", alias) is not None


def test_relative_and_absolute_spellings_agree(tmp_path, monkeypatch):
    root, elsewhere = _session(tmp_path)
    (root / "cam1" / "2000.png").symlink_to(elsewhere / "2000.png")
    monkeypatch.chdir(tmp_path)
    assert refuse_outside(root / "cam1" / "1000.png", "session") is None
    why = refuse_outside(root / "cam1" / "2000.png", "session")
    assert why.startswith(f"{root / 'cam1' / '2000.png'}: not read")
