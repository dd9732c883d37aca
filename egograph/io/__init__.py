"""Readers and writers: MCAP recordings, BVH, real-IMU importers; retargeting."""
