"""The one error type bad input raises, so front ends can print one line."""

from __future__ import annotations

__all__ = ["InputError"]


class InputError(ValueError):
    """Bad user input: a file, key or value that cannot be used.

    ``str(err)`` is the one line a CLI prints: ``PATH: key: what is wrong``.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {problem}")
