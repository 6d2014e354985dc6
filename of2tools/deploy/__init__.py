"""Where the services run: local service processes, the Zenoh router, the ROS stand-in, the secure profile."""
