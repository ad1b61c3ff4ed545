"""LISA: a hierarchical skill-conditioned decision transformer as a LeRobot policy plugin."""
