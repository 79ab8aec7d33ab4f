"""Perception and SLAM pipelines (use geometry, rig and cones; never the CLI)."""
