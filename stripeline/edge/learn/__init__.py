"""A learned part classifier: shape features, a small model exported to ONNX, and its onnxruntime runner."""
