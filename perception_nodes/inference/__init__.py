"""How the networks run: torch as they are, or exported once to ONNX and run by ONNX Runtime or OpenVINO.

    from perception_nodes.inference.backends import Backend, network_runner
    runner = network_runner(model, "yolov5", select=lambda out: (out[0],), example=torch.zeros(1, 3, 736, 1280),
                            backend=Backend("onnxruntime", threads=2), dynamic_hw=True)
    (pred,) = runner(tensor)     # torch tensors in, torch tensors out (on the CPU)

names.py: the back-ends and which are installed (no torch import, for the CLI); backends.py: the runners
and the choice among them (auto: measured); cache.py: the exported files, keyed by the weights, the input
size and the versions, checked before use and rebuilt when damaged; compare.py: back-ends side by side in
the benches.
"""
