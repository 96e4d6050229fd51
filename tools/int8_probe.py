"""int8 for the bundled YOLOv5 (issue 24 item 2): ONNX Runtime static QDQ quantisation of the convolutions
(per-channel int8 weights, uint8 activations; the decode head stays float), calibrated on 16 synthetic TRAIN
scenes (seeds 3000..3015, full and coarse pass inputs), against the fp32 export: the full pass timed
alternately, then `evaluate_detection` on validation scenes 1 000 000.. with each.

    .venv/bin/python tools/int8_probe.py [FRAMES]      # prints both; figures in /tmp/int8_eval.json
"""
import glob, json, os, statistics, sys, time
os.environ.setdefault("ROADSENSE_CACHE", "/tmp/rscache")
import numpy as np, torch
from onnxruntime.quantization import quantize_static, CalibrationDataReader, QuantType, QuantFormat
from onnxruntime.quantization.shape_inference import quant_pre_process
from perception_nodes.params.schema import load_defaults
from perception_nodes.detection.detector import pipeline_from_params
from perception_nodes.inference.backends import OnnxRuntimeRunner
from perception_nodes.synth.drive import render_scene
torch.set_num_threads(1)
p = {**load_defaults("detection_node"), "backend": "onnxruntime", "threads": 1}
pipe, _ = pipeline_from_params(p)
d = pipe.detectors[0]
src = max(glob.glob(os.environ["ROADSENSE_CACHE"] + "/onnx/yolov5-*.onnx"), key=os.path.getmtime)
calib = [render_scene(3000 + i).image for i in range(16)]  # training seeds (3000..: the detector's train range)
class Reader(CalibrationDataReader):
    def __init__(self):
        xs = []
        for f in calib:
            xs.append(d.preprocess(f)[0].numpy())
            xs.append(d.preprocess(f, d.coarse_hw())[0].numpy())
        self.it = iter(xs)
    def get_next(self):
        x = next(self.it, None)
        return None if x is None else {"input": x}
quant_pre_process(src, "/tmp/y_pre.onnx", skip_symbolic_shape=True)
quantize_static("/tmp/y_pre.onnx", "/tmp/y_int8.onnx", Reader(), quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, per_channel=True, op_types_to_quantize=["Conv"])
fp32, int8 = d.runner, OnnxRuntimeRunner("/tmp/y_int8.onnx", 1, "cpu")
x = d.preprocess(render_scene(2_500_003).image)[0]
times = {"fp32": [], "int8": []}
for _ in range(8):
    for name, r in (("fp32", fp32), ("int8", int8)):
        t = time.perf_counter(); r(x); times[name].append((time.perf_counter() - t) * 1e3)
print("full pass ms (median of 8, alternated):", {k: round(statistics.median(v[1:]), 1) for k, v in times.items()})
from perception_nodes.detection.evaluate import evaluate_detection
frames = int(sys.argv[1]) if len(sys.argv) > 1 else 30
out = {}
for name, r in (("fp32", fp32), ("int8", int8)):
    d.runner = r
    f = evaluate_detection(pipe, 1_000_000, frames)
    out[name] = {k: v for k, v in f.items() if k in ("f1", "map50", "per_class", "classes")} or f
    print(name, json.dumps({k: v for k, v in f.items() if k != "ap50"}, default=str)[:1500])
json.dump({"times": times, "eval": out}, open("/tmp/int8_eval.json", "w"), default=str)
