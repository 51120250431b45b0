"""The errors of the in-process runs, in a module of their own: ``daa.runner`` and ``daa.sitl``
both raise them, and neither imports the other for it."""
from __future__ import annotations


class RunFailed(RuntimeError):
    """A run that cannot give a result: an aircraft's logic could not be built, or its simulator."""
