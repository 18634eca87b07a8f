"""`ktc`, the command line (layer 9): `main` parses and dispatches; `ros_commands` holds the
commands that talk to a running graph (switch, param)."""

from .main import main

__all__ = ["main"]
