"""ROS 2 over DDS without a ROS install (the optional ``ros2`` extra: ``cyclonedds``)."""
