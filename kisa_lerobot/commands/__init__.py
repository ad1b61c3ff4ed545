"""The console scripts (``[project.scripts]`` in pyproject.toml) and the ``python -m`` tools.

Each module parses its draccus config through ``kisa_lerobot.cli.command`` (a bad input prints one
line), calls one library function and prints where the result went; the work itself lives in the
library packages, so it can be imported and tested without a command line.
"""
