"""Dense features: DINOv2 (official weights) or the offline descriptors, and neural meshes (paper §3.1)."""
