"""pwmerge's exceptions: one base class, one subclass per kind of problem.

Every error pwmerge raises is a ``pwmerge.Error`` with the fields of the library's error:
``category`` (the kind, as below), ``path`` (the file or folder, or ""), ``tensor`` (the
tensor or field, or ""), ``offset`` (a byte offset into ``path``, or None) and ``detail`` (the
message without the path and tensor). ``str(error)`` is the one-line message the command line
prints.
"""


class Error(Exception):
    """Base class of every pwmerge error."""

    def __init__(self, message, category="", path="", tensor="", offset=None, detail=""):
        super().__init__(message)
        self.category = category
        self.path = path
        self.tensor = tensor
        self.offset = offset
        self.detail = detail


class IoError(Error):
    """The operating system refused (open, read, write, rename, map)."""


class FormatError(Error):
    """Bytes that do not follow the file format."""


class ShapeError(Error):
    """Shapes or ranks that do not fit together."""


class DtypeError(Error):
    """An element type that cannot be used here."""


class ConfigError(Error):
    """An invalid configuration field (adapter_config.json, a profile, a recipe)."""


class NumericError(Error):
    """A non-finite value or a failed factorisation."""


class InterfaceError(Error):
    """The frozen action interface would change."""


class UsageError(Error, ValueError):
    """The caller asked for something inconsistent (an unknown option, a bad value)."""


class UnsupportedError(Error):
    """Valid input that pwmerge cannot merge exactly."""


_TYPES = {
    "io": IoError,
    "format": FormatError,
    "shape": ShapeError,
    "dtype": DtypeError,
    "config": ConfigError,
    "numeric": NumericError,
    "interface": InterfaceError,
    "usage": UsageError,
    "unsupported": UnsupportedError,
}


def error_type(category):
    """The exception class of a category name ("format", "usage", ...)."""
    return _TYPES.get(category, Error)
