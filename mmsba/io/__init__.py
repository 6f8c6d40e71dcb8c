"""The project's file formats (docs/formats.md): readers that name file, line and column of bad
input, and writers that write to a temporary file and rename."""

from mmsba.io.errors import InputError

__all__ = ["InputError"]
