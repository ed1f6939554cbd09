"""placerec.proto: gRPC protocol definitions and their generated stubs."""
