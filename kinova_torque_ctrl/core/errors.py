"""The package's root exception type.

Every error class of the package derives from `KtcError` and keeps its own standard base
(`ModelError(KtcError, ValueError)`), so that a caller may catch either. Base layer: imports
nothing of the package.
"""

from __future__ import annotations


class KtcError(Exception):
    """The package's root error; catch it to catch any refusal of ours."""
