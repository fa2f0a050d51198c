"""The one exception type for bad user input.

Library code raises `InputError` with a one-line message that names the file and the problem;
the CLI prints it as ``error: ...`` and exits non-zero, without a traceback; it does the same for a
full disk, which `disk_full` recognises behind whatever error a library wraps it in.
"""

from __future__ import annotations

import errno


class InputError(ValueError):
    """Bad input data or arguments: missing files, wrong sizes, corrupt content. The message is kept on
    one line (runs of whitespace, newlines included, become one space), whatever a wrapped library's
    explanation pasted into it."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


def disk_full(error: BaseException | None) -> OSError | None:
    """The "no space left on device" OSError behind `error` (itself or one it was raised from or
    while handling: torch.save reports a failed write as a RuntimeError), or None."""
    while error is not None:
        if isinstance(error, OSError) and error.errno == errno.ENOSPC:
            return error
        error = error.__cause__ or error.__context__
    return None
