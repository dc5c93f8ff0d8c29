"""One small synthetic session for the calibration CLI tests: rendered, detected and calibrated once,
then handed to each test as a fresh copy it may damage.

Every copy lives at the same path (``<base>/session``): the detection cache in ``SESSION/.cellkit`` is
keyed by absolute path, size and mtime, so a copy at the same path (``copytree`` keeps mtimes) reuses
the detections made once here and a test pays only for the images it changes.
"""

from __future__ import annotations

import os
import shutil
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from cellkit.cli import main
from cellkit.io.synth.session import write_synth_session

# The synthetic cell is made for six cameras; three of them rarely see the board together (small, distant
# boards, squares of 4-6 px). Seed 108 with 36 sets gives the pairs cam1-cam2 4 shared sets, cam1-cam3 and
# cam2-cam3 3 each (at least 3 make a pair-graph edge): a connected rig from ~130 images.
SEED, N_SETS, N_CLOSEUPS, N_CAMERAS = 108, 36, 8, 3


@dataclass(frozen=True)
class SynthSession:
    work: Path          # where every test's copy is made
    pristine: Path      # the untouched session, with its detection cache for ``work``
    calibration: Path   # `cellkit calibrate` of the pristine session (read-only reference)


@pytest.fixture(scope="session")
def synth_session(tmp_path_factory) -> SynthSession:
    base = tmp_path_factory.mktemp("cli_session")
    work = base / "session"
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        write_synth_session(work, seed=SEED, n_sets=N_SETS, n_closeups=N_CLOSEUPS, n_cameras=N_CAMERAS,
                            executor=pool)
    calibration = base / "reference_calibration.json"
    assert main(["calibrate", str(work), "--jobs", "2", "--out", str(calibration)]) == 0
    os.chmod(calibration, 0o444)
    pristine = base / "pristine"
    shutil.copytree(work, pristine)
    return SynthSession(work, pristine, calibration)


@pytest.fixture
def cell(synth_session) -> Path:
    """A fresh copy of the session (detection cache included) that the test may damage."""
    work = synth_session.work
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(synth_session.pristine, work)
    return work


@pytest.fixture
def reference_calibration(synth_session) -> Path:
    return synth_session.calibration


@pytest.fixture
def cli(capsys):
    """Run ``cellkit ARGS`` in this process: returns (exit code, stdout, stderr)."""
    def run(*args) -> tuple[int, str, str]:
        capsys.readouterr()
        try:
            rc = main([str(a) for a in args])
        except SystemExit as exc:  # argparse usage errors
            rc = exc.code
        out, err = capsys.readouterr()
        return rc, out, err
    return run

