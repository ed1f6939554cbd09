"""placerec.service: ONNX runtime, recognizer, REST and gRPC servers, settings, CLI. Never imports torch."""
