"""Store an ONNX model's float32 weights as float16 (compute stays float32 via Cast nodes).

One-off tool that made the *_fp16.onnx files here (needs the `onnx` package, which cellkit itself does not).
"""
import sys
import numpy as np
import onnx
from onnx import helper, numpy_helper, TensorProto

def convert(src, dst, min_size=16):
    model = onnx.load(src)
    g = model.graph
    new_inits, casts = [], []
    for init in g.initializer:
        if init.data_type == TensorProto.FLOAT and np.prod(init.dims) >= min_size:
            arr = numpy_helper.to_array(init)
            half = numpy_helper.from_array(arr.astype(np.float16), init.name + "__fp16")
            new_inits.append(half)
            casts.append(helper.make_node("Cast", [half.name], [init.name], to=TensorProto.FLOAT, name=init.name + "__cast"))
        else:
            new_inits.append(init)
    del g.initializer[:]
    g.initializer.extend(new_inits)
    nodes = list(g.node)
    del g.node[:]
    g.node.extend(casts + nodes)
    onnx.checker.check_model(model)
    onnx.save(model, dst)

if __name__ == "__main__":  # python make_fp16.py movenet_multipose_lightning ... (run beside the originals)
    for name in sys.argv[1:]:
        convert(f"{name}.onnx", f"{name}_fp16.onnx")
