"""The benchmark (`of2 bench`): its harness and helper roles, the controllers' and the ROS bridge's costs."""
