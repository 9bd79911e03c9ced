"""The model file's contract (format tag, tensor names, opset), shared by the exporter and the runner without importing onnx."""

# The runner refuses files whose `stripeline.format` differs: bump it when the contract changes.
FORMAT = "stripeline-part-classifier/1"
OPSET = 17
INPUT = "features"
OUTPUT_PROBABILITIES = "probabilities"
OUTPUT_NOVELTY = "novelty"
