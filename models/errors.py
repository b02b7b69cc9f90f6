"""The project's error base class: what the command line reports as one message and exit code 2."""

from __future__ import annotations


class ActiveFLSError(Exception):
    """A problem with the user's input, data or files, with a message that names it."""
