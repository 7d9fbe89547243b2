"""The robot: its MJCF description, the motion representation, datasets and motion libraries."""
