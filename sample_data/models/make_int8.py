"""Quantise MoveNet MultiPose's MobileNetV2 backbone to int8 (static, QDQ): movenet_multipose_lightning_int8.onnx.

One-off tool like make_fp16.py (needs the `onnx` package, which cellkit itself does not, and onnxruntime's
quantisation tools). Run it beside the float32 original:

    python make_int8.py movenet_multipose_lightning.onnx [--videos ../pose2sim_trial/videos]

What is quantised: the backbone's convolutions (the 51 under ``.../model_1/model/`` except the first,
``Conv1``), per output channel, int8 weights and uint8 activations, their ranges taken (min/max) from
16 calibration images: frames 0, 3, 6, 9 of each Pose2Sim demo video, prepared the way `MoveNet` does
(longer side 256, zero padding to multiples of 32). Left in float: the first convolution, the FPN and the
heads (centre, box, keypoint heatmap / offset / regression) -- quantising those as well moves keypoints by a
median of 11-20 px (p95 25-230 px) on the Pose2Sim frames; this file moves them by a median of 3 px.
MinMax calibration is deterministic: the same inputs give the same bytes (sha256 in PROVENANCE.md).
"""
import argparse
import tempfile
from pathlib import Path

import cv2
import numpy as np
import onnx
from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

HERE = Path(__file__).resolve().parent
BACKBONE = "center_net_mobile_net_v2fpn_feature_extractor/model_1/model/"


def calibration_images(videos: Path) -> list[np.ndarray]:
    """(1, h, w, 3) uint8 network inputs: frames 0, 3, 6, 9 of each video, longer side 256, padded to 32."""
    out = []
    for video in sorted(videos.glob("*.mp4")):
        capture = cv2.VideoCapture(str(video))
        for index in range(10):
            ok, bgr = capture.read()
            if not ok:
                break
            if index % 3:
                continue
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            h, w = rgb.shape[:2]
            scale = 256 / max(h, w)
            nh, nw = round(h * scale), round(w * scale)
            padded = np.zeros((-(-nh // 32) * 32, -(-nw // 32) * 32, 3), np.uint8)
            padded[:nh, :nw] = cv2.resize(rgb, (nw, nh), interpolation=cv2.INTER_AREA)
            out.append(padded[None])
    return out


class Reader(CalibrationDataReader):
    def __init__(self, images):
        self._feeds = iter([{"serving_default_input:0": image} for image in images])

    def get_next(self):
        return next(self._feeds, None)


def convert(src: Path, dst: Path, videos: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        model = onnx.load(str(pre))
        names = [n.name for n in model.graph.node if n.op_type == "Conv"]
        keep_float = [n for n in names if not (BACKBONE in n.split(";")[0] and "Conv1_" not in n.split(";")[0])]
        quantize_static(str(pre), str(dst), Reader(calibration_images(videos)), quant_format=QuantFormat.QDQ,
                        op_types_to_quantize=["Conv"], per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, calibrate_method=CalibrationMethod.MinMax,
                        nodes_to_exclude=keep_float)
    print(f"{dst}: {len(names) - len(keep_float)} of {len(names)} convolutions int8")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", type=Path, help="movenet_multipose_lightning.onnx (float32)")
    parser.add_argument("--videos", type=Path, default=HERE.parent / "pose2sim_trial" / "videos")
    parser.add_argument("--out", type=Path, default=HERE / "movenet_multipose_lightning_int8.onnx")
    args = parser.parse_args()
    convert(args.source, args.out, args.videos)
