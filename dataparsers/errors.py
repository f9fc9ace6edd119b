"""The one error type of the readers."""


class DataError(Exception):
    """A sequence cannot be read. The message names the file and the problem."""
