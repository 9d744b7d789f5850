"""Videos, the CO3D layout, labels and video filtering."""

from uns_pose.data.co3d import CategoryVideos, list_categories, read_category, read_video, write_annotations
from uns_pose.data.types import Frame, Video, evenly_spaced

__all__ = ["CategoryVideos", "Frame", "Video", "evenly_spaced", "list_categories", "read_category", "read_video", "write_annotations"]
