"""People: keypoint schemas, ONNX pose estimators, the operator, view selection, 3-D lifting."""
