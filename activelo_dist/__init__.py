"""activelo-dist: Ray-distributed active training (ITSS + AIS) for deep LiDAR odometry."""

__version__ = "0.1.0"
