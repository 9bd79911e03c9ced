"""A learned part classifier: shape features, a small model exported to ONNX, and its onnxruntime runner."""

from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
# The shipped model for the default classes (rebuilt by the command in docs/classifier.md) and the
# default recipe with `classifier` pointing at it.
DEFAULT_MODEL = PACKAGE_DIR / "default_model.onnx"
LEARNED_RECIPE = PACKAGE_DIR / "learned_recipe.toml"
# The reconstructed training parts (features, labels) the shipped model was fitted on: its training
# command's --parts-cache, so the model can be refitted (and checked byte for byte) without rendering.
DEFAULT_PARTS = PACKAGE_DIR / "default_model_parts.npz"
