"""Cone detection: YOLOv5 in torch (architecture, original checkpoints, NMS, ONNX)."""
