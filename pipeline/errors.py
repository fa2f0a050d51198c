"""The one exception type for bad user input.

Library code raises `InputError` with a one-line message that names the file and the problem;
the CLI prints it as ``error: ...`` and exits non-zero, without a traceback.
"""


class InputError(ValueError):
    """Bad input data or arguments: missing files, wrong sizes, corrupt content."""
