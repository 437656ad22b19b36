"""The replay's one error type (every module of the replay raises it)."""


class ReplayError(Exception):
    """Bad input or a failure to write the results; the message is one line."""
