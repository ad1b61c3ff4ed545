"""LCBC: a language-conditioned decision transformer as a LeRobot policy plugin."""
