"""The one error type FruitSplat raises for bad input: the CLI prints its message, no trace."""


class FruitSplatError(RuntimeError):
    """Input FruitSplat cannot use (unreadable video, too few registered frames, ...).

    The message says what was found and what to try; no partial result is left behind
    as if it were one.
    """
