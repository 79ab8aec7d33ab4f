"""``fsai reference``: truth from the car's own sensors (LiDAR cones, one GTSAM batch graph)."""
