"""The one exception type for user mistakes: the CLI prints its message without a traceback."""


class MshumanError(Exception):
    """A problem the user can fix (missing file, unknown name, bad option); the message says how."""
