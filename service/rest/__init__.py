"""The REST transport: a FastAPI app of one router per resource."""
