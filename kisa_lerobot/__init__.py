"""KISA for LeRobot."""
