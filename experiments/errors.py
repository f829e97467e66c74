"""The one exception type for user mistakes: the CLI prints it as one line and exits non-zero."""

from __future__ import annotations


class UserError(Exception):
    """A mistake the user can fix (bad path, bad config, existing run folder...).

    ``rostrack`` prints ``rostrack: error: <message>`` on stderr and exits with ``exit_code``;
    no traceback. Raise it with a message that names the file, the key and what is allowed.
    """

    exit_code = 2


class ConfigError(UserError, ValueError):
    """A run config that does not validate (also a ``ValueError`` for library callers)."""
