"""hill_rig_ros: a virtual Hill-type muscle-tendon rig (Guenther et al. 2007) with ROS 2 nodes."""

__version__ = "0.1.0"
