"""The one exception type for bad user input.

Library code raises `DexdrakeError` (or a subclass) with a message that names the problem and the fix;
the command line prints it as one line and exits non-zero instead of showing a traceback.
"""


class DexdrakeError(Exception):
    """Bad input or an unmet precondition a user can fix (missing file, unknown name, bad YAML key)."""
