"""Export trained models to portable formats (ONNX)."""
