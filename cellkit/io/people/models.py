"""Model files: the ONNX pose models and the trained view-selection forest (skops, or joblib)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from cellkit.core.errors import InputError
from cellkit.core.people.view_selection import ViewSelector, pack_forests

VIEW_MODEL_FORMAT = "cellkit.view_model/1"
SAMPLE_MODELS = Path(__file__).resolve().parents[3] / "sample_data" / "models"
MODEL_FILES = {"movenet": ("movenet_multipose_lightning_fp16.onnx",),
               "movenet-int8": ("movenet_multipose_lightning_int8.onnx",),
               "blazepose": ("pose_detection_fp16.onnx", "pose_landmark_full_fp16.onnx")}


def read_model_bytes(path: str | Path) -> bytes:
    """The bytes of an ONNX model file, checked to parse as ONNX.

    Raises
    ------
    InputError
        Missing or unreadable file, or a file that onnxruntime cannot load as an ONNX model.
    """
    import onnxruntime as ort

    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read model file ({exc.strerror or exc})") from None
    if not data:
        raise InputError(f"{path}: model file is empty")
    try:
        options = ort.SessionOptions()
        options.log_severity_level = 3
        ort.InferenceSession(data, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for bad protobufs
        raise InputError(f"{path}: not an ONNX model onnxruntime can load ({str(exc).splitlines()[0][:200]})") from None
    return data


def model_paths(name: str, folder: str | Path | None = None) -> tuple[Path, ...]:
    """The file(s) of pose model ``name`` (``movenet``, ``movenet-int8`` or ``blazepose``) in ``folder``
    (default: sample_data/models)."""
    if name not in MODEL_FILES:
        raise InputError(f"unknown pose model {name!r}; use one of {', '.join(MODEL_FILES)}")
    folder = SAMPLE_MODELS if folder is None else Path(folder)
    return tuple(folder / f for f in MODEL_FILES[name])


def load_estimator(name: str, folder: str | Path | None = None, threads: int = 1, **options):
    """A ready pose estimator: ``movenet`` / ``movenet-int8`` (`MoveNet`) or ``blazepose`` (`BlazePose`).

    ``movenet-int8`` is MoveNet with its backbone quantised to int8 (sample_data/models/make_int8.py):
    0.8x the CPU time on a CPU with AVX-512 VNNI, keypoints a median of 3-5 px from the float model's, a little
    less accurate (benchmarks/pose.py, sample_data/models/PROVENANCE.md).

    Raises
    ------
    InputError
        Unknown name, a missing file, or a file that is not an ONNX model (or not the expected one).
    """
    from cellkit.core.people.estimators import BlazePose, EstimatorError, MoveNet

    paths = model_paths(name, folder)
    blobs = [read_model_bytes(p) for p in paths]
    try:
        if name.startswith("movenet"):
            return MoveNet(blobs[0], threads=threads, **options)
        return BlazePose(blobs[0], blobs[1], threads=threads, **options)
    except EstimatorError as exc:
        raise InputError(f"{', '.join(map(str, paths))}: {exc}") from None


def _versions() -> dict:
    import sklearn

    import cellkit

    return {"sklearn": sklearn.__version__, "cellkit": getattr(cellkit, "__version__", "0")}


def save_view_model(model: ViewSelector, path: str | Path) -> Path:
    """Save a view-selection model: skops (``.skops``, the default) or joblib (``.joblib``/``.pkl``)."""
    path = Path(path)
    doc = {"format": VIEW_MODEL_FORMAT, "versions": _versions(), "cameras": list(model.cameras),
           "params": dict(model.params), "forests": list(model.forests)}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix in (".joblib", ".pkl"):
        import joblib

        joblib.dump(doc, tmp)
    else:
        import skops.io as sio

        sio.dump(doc, tmp)
    tmp.replace(path)
    return path


def load_view_model(path: str | Path, allow_version_mismatch: bool = False) -> ViewSelector:
    """Load a model written by `save_view_model`.

    Raises
    ------
    InputError
        Missing, corrupt or foreign file; a skops file holding types other than scikit-learn's forest
        and numpy; or a model saved with another scikit-learn minor version (unless allowed).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: view model file does not exist")
    try:
        if path.suffix in (".joblib", ".pkl"):
            import joblib

            doc = joblib.load(path)
        else:
            import skops.io as sio

            untrusted = sio.get_untrusted_types(file=path)
            foreign = [t for t in untrusted if not t.startswith(("sklearn.", "numpy."))]
            if foreign:
                raise InputError(f"{path}: view model holds unexpected types {', '.join(foreign[:5])}; refusing to load")
            doc = sio.load(path, trusted=untrusted)
    except InputError:
        raise
    except Exception as exc:  # corrupt zip / pickle: many exception types
        raise InputError(f"{path}: not a readable view model ({type(exc).__name__}: {str(exc)[:200]})") from None
    if not isinstance(doc, dict) or doc.get("format") != VIEW_MODEL_FORMAT:
        raise InputError(f"{path}: not a cellkit view model (format {VIEW_MODEL_FORMAT} expected)")
    saved, now = doc.get("versions", {}).get("sklearn", "?"), _versions()["sklearn"]
    if saved.split(".")[:2] != now.split(".")[:2] and not allow_version_mismatch:
        raise InputError(f"{path}: saved with scikit-learn {saved}, this is {now}; retrain the model "
                         "(cellkit views train) or load with allow_version_mismatch=True")
    forests = tuple(doc["forests"])
    if len(forests) != len(doc["cameras"]) or not all(hasattr(f, "estimators_") for f in forests):
        raise InputError(f"{path}: view model is incomplete (forests and cameras do not match)")
    return ViewSelector(tuple(doc["cameras"]), forests, pack_forests(list(forests)), dict(doc["params"]))


def sample_digest(data: bytes) -> str:
    """sha256 of model bytes (to compare with PROVENANCE.md)."""
    return hashlib.sha256(data).hexdigest()
