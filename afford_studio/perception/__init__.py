"""Perception: RGB-D scene files, point clouds, features and segmentation."""
