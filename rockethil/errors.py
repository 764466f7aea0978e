"""User-facing errors.

Anything a user can get wrong (a configuration value, a file, a command-line option, a port) raises
`UserError` (or its subclass `ConfigError`) with a one-line message that names the problem: the
field, the value and what was expected. `rockethil.cli` prints it on one line and exits with code 2,
never with a traceback.
"""


class UserError(Exception):
    """A mistake in the user's input; the message is shown as-is on one line (exit code 2)."""


class ConfigError(UserError):
    """An invalid configuration value. The message names the field, the value and what was expected."""
