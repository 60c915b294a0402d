"""Torch side of amot: model definitions, training, checkpoint loading, ONNX export."""
