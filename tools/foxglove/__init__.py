"""The Foxglove view of a run: the robot in 3D, mode changes as log records, a live server."""
