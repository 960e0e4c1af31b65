"""The one exception type for user mistakes: the CLI prints its message without a traceback."""


class MshumanError(Exception):
    """A problem the user can fix (missing file, unknown name, bad option); the message says how."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, with one line saying what was kept and how to go on (the CLI prints it and exits with 130)."""
