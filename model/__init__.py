"""ADen: sparse-view camera poses from a generator of hypotheses and a discriminator that ranks them."""

__version__ = "0.1.0"
