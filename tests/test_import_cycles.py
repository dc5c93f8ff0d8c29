"""Layering: no two cellkit modules import each other, directly or round a circle (scripts/import_cycles.py)."""

import importlib.util
from pathlib import Path

_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "import_cycles.py"
_spec = importlib.util.spec_from_file_location("import_cycles", _SCRIPT)
import_cycles = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(import_cycles)


def test_cellkit_has_no_import_cycles():
    assert import_cycles.import_cycles() == []


def test_the_check_sees_cycles_through_lazy_and_relative_imports(tmp_path):
    # a -> b at module level, b -> c inside a function (from-import of a module), c -> a relatively;
    # d only imports a name of a, so it joins no cycle
    package = tmp_path / "cellkit"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("import cellkit.sub.b\n")
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "b.py").write_text("def f():\n    from cellkit.sub import c\n")
    (package / "sub" / "c.py").write_text("from ..a import x\n")
    (package / "d.py").write_text("from cellkit.a import x\n")
    graph = import_cycles.module_imports(package)
    assert graph["cellkit.sub.b"] == {"cellkit.sub.c"}
    assert graph["cellkit.sub.c"] == {"cellkit.a"}
    assert import_cycles.import_cycles(graph) == [["cellkit.a", "cellkit.sub.b", "cellkit.sub.c"]]
