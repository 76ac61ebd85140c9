"""Errors raised for bad input anywhere in twinrotor.

A :class:`TwinrotorInputError` names the bad field or value and what is valid; the CLI turns it
into a message on standard error and exit status 2, without a traceback.
"""

__all__ = ["TwinrotorInputError", "DivergedError"]


class TwinrotorInputError(ValueError):
    """Refused input: a bad parameter, file, option or value.

    The message names the field or value and what is valid; the CLI prints it in one line and
    exits with status 2.

    Examples
    --------
    >>> import twinrotor as tr
    >>> try:
    ...     tr.simulate("no-such-scheme")
    ... except tr.TwinrotorInputError as e:
    ...     print("refused")
    refused
    """


class DivergedError(RuntimeError):
    """A simulation produced non-finite or runaway values."""

    def __init__(self, message, time=None):
        super().__init__(message)
        self.time = time
