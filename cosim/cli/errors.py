"""The command line's one error type and exit statuses (standard library only)."""

#: Exit status of an expected failure (a bad option, file or request): one ``error:`` line.
EXIT_USAGE = 2


class CLIError(Exception):
    """An expected failure, reported as one line."""
