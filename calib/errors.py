"""The package's own error: bad input, stated in one line.

Every check of what a user gave (a file, a value, an option, a pose) raises
:class:`HandeyeError` with what was expected and what came, naming the file or
the value. The command line prints such an error as one line and exits 2;
any other exception is a bug (exit 1). ``HandeyeError`` is a ``ValueError``,
so argparse's ``type=`` converters and callers that catch ``ValueError`` keep
working.
"""

from __future__ import annotations

__all__ = ["HandeyeError"]


class HandeyeError(ValueError):
    """Bad input: a damaged file, an absurd value, an option the data contradict."""
