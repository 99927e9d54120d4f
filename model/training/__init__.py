"""Training: `aden train`, its data sources (images, or cached backbone stems) and the loop."""
