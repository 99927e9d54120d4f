"""Data: the CO3D v2 loader (RelPose++'s reading of it), set batching, and `aden render`'s CO3D-like captures.

Rendering modules import moderngl and trimesh; they are not imported here, so the loader works without them.
"""

from model.data.cameras import normalize_cameras, optical_axes_point
from model.data.co3d import CO3DDataset, SequenceEntry, build_index, make_test_orders, mask_to_bbox
from model.data.collate import collate_sets

__all__ = [
    "CO3DDataset",
    "SequenceEntry",
    "build_index",
    "collate_sets",
    "make_test_orders",
    "mask_to_bbox",
    "normalize_cameras",
    "optical_axes_point",
]
