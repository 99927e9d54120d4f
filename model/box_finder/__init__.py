"""The box finder: where the object is in a photo sent without a box (network, locating, runtime, training)."""
