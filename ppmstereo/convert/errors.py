"""The converter's error type."""

from ppmstereo.errors import UserError


class ConversionError(UserError):
    """A released file, a manifest or a name map does not fit: always one line naming the keys."""


__all__ = ["ConversionError"]
