"""The built-in simulator: the embedded default robot (worlds, cameras, kinematics, pedestrians, failures)."""
