"""SLAM service: depth frames in, camera poses and loop-corrected trajectories out (see README.md)."""
