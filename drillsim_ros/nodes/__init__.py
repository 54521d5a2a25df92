"""ROS 2 nodes: thin rclpy adapters around the runtime / sweep / replay logic."""
