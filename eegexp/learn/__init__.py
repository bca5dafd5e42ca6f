"""The learning code shared by train, evaluate and predict (paper 2.3): data (crop, targets,
split, batches), inputs (normalization), models (timm, weights, device), the training loop,
inference and latency, ONNX export."""
