"""The one exception type that mixioc raises for bad input."""


class MixiocError(ValueError):
    """Bad input or a corrupt file, with a one-line message naming the problem.

    The CLI prints the message and exits non-zero without a traceback; from Python it is an
    ordinary `ValueError`.
    """
