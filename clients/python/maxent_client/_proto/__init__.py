"""Stubs generated from proto/proto by ../../generate.sh (protoc via grpcio-tools)."""
