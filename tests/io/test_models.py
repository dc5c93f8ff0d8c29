import numpy as np
import pytest

from cellkit.core.errors import InputError
from cellkit.core.people.estimators import MoveNet
from cellkit.core.synth.people import synthesize_people
from cellkit.core.people.view_selection import train_view_selector, view_features
from cellkit.io.people.models import VIEW_MODEL_FORMAT, load_estimator, load_view_model, read_model_bytes, save_view_model


@pytest.fixture(scope="module")
def trained():
    data = synthesize_people(seed=6, n_users=2, frames_per_zone=10)
    X = view_features(data.keypoints)
    return train_view_selector(X, data.labels(), data.names, n_estimators=5), X


@pytest.mark.parametrize("name", ["model.skops", "model.joblib"])
def test_view_model_round_trip(tmp_path, trained, name):
    model, X = trained
    save_view_model(model, tmp_path / name)
    back = load_view_model(tmp_path / name)
    assert back.cameras == model.cameras and back.params == model.params
    np.testing.assert_array_equal(back.predict_proba(X), model.predict_proba(X))


def test_corrupt_and_foreign_view_models(tmp_path, trained):
    (tmp_path / "bad.skops").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(InputError, match="bad.skops: not a readable view model"):
        load_view_model(tmp_path / "bad.skops")
    with pytest.raises(InputError, match="does not exist"):
        load_view_model(tmp_path / "none.skops")
    import joblib

    joblib.dump({"something": 1}, tmp_path / "other.joblib")
    with pytest.raises(InputError, match="not a cellkit view model"):
        load_view_model(tmp_path / "other.joblib")


def test_version_mismatch_is_refused_unless_allowed(tmp_path, trained):
    import joblib

    model, X = trained
    doc = {"format": VIEW_MODEL_FORMAT, "versions": {"sklearn": "0.24.2"}, "cameras": list(model.cameras),
           "params": model.params, "forests": list(model.forests)}
    joblib.dump(doc, tmp_path / "old.joblib")
    with pytest.raises(InputError, match="saved with scikit-learn 0.24.2"):
        load_view_model(tmp_path / "old.joblib")
    assert load_view_model(tmp_path / "old.joblib", allow_version_mismatch=True).cameras == model.cameras


def test_onnx_files(tmp_path):
    (tmp_path / "fake.onnx").write_text("definitely not protobuf")
    with pytest.raises(InputError, match="fake.onnx: not an ONNX model"):
        read_model_bytes(tmp_path / "fake.onnx")
    (tmp_path / "empty.onnx").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_model_bytes(tmp_path / "empty.onnx")
    assert isinstance(load_estimator("movenet"), MoveNet)
    assert isinstance(load_estimator("movenet-int8", input_size=192), MoveNet)
    with pytest.raises(InputError, match="unknown pose model"):
        load_estimator("openpose")
    with pytest.raises(InputError, match="cannot read model file"):
        load_estimator("blazepose", folder=tmp_path)
