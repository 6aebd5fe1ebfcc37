"""Per-frame inference: the estimator protocol, face detection, preprocessing, the ONNX gaze
model and the decoding of its outputs.
"""
