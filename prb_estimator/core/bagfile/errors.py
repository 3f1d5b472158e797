"""Errors of the bag tools (ValueError, so `prb` prints them as a clear one-line error)."""


class BagError(ValueError):
    """A bag that cannot be read or written as asked; the message says why."""


class TruncatedBagError(BagError):
    """The bag ends early (a recording that was not closed, or a cut file)."""
