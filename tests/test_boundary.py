"""Layering: cellkit.core must stay free of UI libraries (checked in a fresh interpreter)."""

import subprocess
import sys

UI_ROOTS = ("panel", "param", "bokeh", "holoviews", "pyvista")


def _loaded_ui_modules(module: str) -> list[str]:
    code = (
        f"import sys, importlib, pkgutil, {module}\n"
        f"pkg = sys.modules['{module}']\n"
        "for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "    importlib.import_module(info.name)\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {UI_ROOTS!r}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return eval(out.stdout.strip().splitlines()[-1])


def test_core_loads_no_ui_module():
    assert _loaded_ui_modules("cellkit.core") == []


def test_io_loads_no_ui_module():
    assert _loaded_ui_modules("cellkit.io") == []


def test_the_boundary_check_can_fail():
    # the same probe sees panel when a module that imports it is loaded
    code = "import sys, panel; print(sorted(m for m in sys.modules if m.split('.')[0] == 'panel')[:1])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "['panel']"


def _loaded_cellkit_packages(module: str) -> list[str]:
    code = (
        f"import sys, importlib, pkgutil, {module}\n"
        f"pkg = sys.modules['{module}']\n"
        "for info in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "    importlib.import_module(info.name)\n"
        "print(sorted({'.'.join(m.split('.')[:3]) for m in sys.modules if m.startswith('cellkit.')}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return eval(out.stdout.strip().splitlines()[-1])


def test_calibration_and_people_halves_do_not_import_each_other():
    # the halves share only core's own errors, geometry, lens models and triangulation; synthetic cells sit
    # above both
    shared = {"cellkit.core.errors", "cellkit.core.geometry", "cellkit.core.lens", "cellkit.core.triangulate"}
    calib = set(_loaded_cellkit_packages("cellkit.core.calib")) - shared
    people = set(_loaded_cellkit_packages("cellkit.core.people")) - shared
    assert calib == {"cellkit.core", "cellkit.core.calib"}
    assert people == {"cellkit.core", "cellkit.core.people"}


def test_the_other_sensors_build_on_calibration_and_nothing_builds_on_them():
    # hand-eye and depth use the camera calibration (boards, intrinsics, poses); neither half imports them
    shared = {"cellkit.core.errors", "cellkit.core.geometry", "cellkit.core.lens", "cellkit.core.triangulate"}
    sensors = set(_loaded_cellkit_packages("cellkit.core.sensors")) - shared
    assert sensors == {"cellkit.core", "cellkit.core.calib", "cellkit.core.sensors"}
