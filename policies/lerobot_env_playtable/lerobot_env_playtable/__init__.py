"""The Playtable benchmark as a LeRobot env plugin (lerobot-eval --env.type=playtable)."""
