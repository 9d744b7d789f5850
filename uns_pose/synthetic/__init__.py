"""The sample-data generator (CO3D-layout videos and in-the-wild test images, ground truth kept apart)."""
