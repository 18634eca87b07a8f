"""How a child process ended, in words (the launcher's and the Kortex bridge's messages)."""

from __future__ import annotations

import signal


def describe_exit(code: int | None) -> str:
    """A `Popen.returncode` as "exit code N", "killed by SIGKILL" or "still running"."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"
