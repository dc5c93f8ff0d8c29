"""Writing files safely: atomic replacement, and JSON laid out for people to read.

`replacing` is how every cellkit writer replaces a file (calibrations, exports, zones, labels, runs), and
`write_text` replaces a text file with it; `emit_json` streams the JSON text of a calibration with matrices kept on one line a row.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from cellkit.core.errors import CalibrationError

__all__ = ["emit_json", "replacing", "write_text"]


@contextmanager
def replacing(path: Path) -> Iterator[Path]:
    """Write to a temporary sibling of ``path`` and move it over ``path`` only when writing succeeded.

    Yields the temporary path (same folder, same suffix, so format-sniffing writers such as
    ``cv2.FileStorage`` behave). A crash or an exception leaves the previous ``path`` untouched and
    removes the temporary file; ``os.replace`` is atomic on one file system.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        with open(tmp, "rb+") as f:  # flush to disk before the rename makes it visible
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp creates 0600
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: Path, text: str) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) through `replacing`; returns ``path``."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


def emit_json(value: object, depth: int, where: str) -> Iterator[str]:
    """JSON text in chunks; lists of numbers stay on one line so K and R read as matrices."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    pad, inner = "  " * depth, "  " * (depth + 1)
    if isinstance(value, dict):
        if not value:
            yield "{}"
            return
        yield "{\n"
        for i, (key, item) in enumerate(value.items()):
            if not isinstance(key, (str, int, float, bool)) or isinstance(key, bool):
                raise CalibrationError(f"{where} has a key {key!r} that JSON cannot hold (keys must be text)")
            yield f"{inner}{json.dumps(str(key), ensure_ascii=False)}: "
            yield from emit_json(item, depth + 1, f"{where}.{key}")
            yield ",\n" if i < len(value) - 1 else "\n"
        yield pad + "}"
    elif isinstance(value, (list, tuple)):
        items = [v.tolist() if isinstance(v, np.ndarray) else v for v in value]
        if not items or all(not isinstance(v, (dict, list, tuple)) for v in items):
            yield "[" + ", ".join(_json_scalar(v, f"{where}[{i}]") for i, v in enumerate(items)) + "]"
            return
        yield "[\n"
        for i, item in enumerate(items):
            yield inner
            yield from emit_json(item, depth + 1, f"{where}[{i}]")
            yield ",\n" if i < len(items) - 1 else "\n"
        yield pad + "]"
    else:
        yield _json_scalar(value, where)


def _json_scalar(value: object, where: str) -> str:
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value)) if math.isfinite(value) else "null"  # JSON has no NaN
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    raise CalibrationError(f"{where} is a {type(value).__name__}, which a JSON calibration file cannot hold")
