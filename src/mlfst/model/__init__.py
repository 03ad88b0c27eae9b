"""The model: `networks` (the two architectures), `module` (`MLFSTModule`, the Lightning module
and its losses, and `load_model`), `train` (the train stage) and `export` (ONNX, MLflow and the
metadata a model needs to run alone).
"""
