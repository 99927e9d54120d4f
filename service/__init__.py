"""The REST/gRPC pose service (built on `model`); the server itself arrives with issue 5."""
