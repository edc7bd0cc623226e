"""The model store: manifests, object sets, ONNX sessions, loaded and validated at start-up."""
