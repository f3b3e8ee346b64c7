"""gdance corpus: from motion-capture recordings to a searchable grain corpus."""

from .bvh import format_bvh, parse_bvh, read_bvh, write_bvh
from .errors import BVHError, CorpusError, GdanceError
from .fk import figure_height, fk_motion, forward_kinematics
from .motion import EndSite, Motion, Skeleton

__all__ = [
    "BVHError",
    "CorpusError",
    "EndSite",
    "GdanceError",
    "Motion",
    "Skeleton",
    "figure_height",
    "fk_motion",
    "format_bvh",
    "forward_kinematics",
    "parse_bvh",
    "read_bvh",
    "write_bvh",
]
