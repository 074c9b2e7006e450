"""The one exception type for bad user input: printed as one line, exit status 2."""


class UserError(Exception):
    """Bad input (unknown test or key, out-of-range value, missing file): one clear line."""
