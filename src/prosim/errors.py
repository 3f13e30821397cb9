"""Errors that prosim reports to users.

Every error a user can cause (a bad file, record, field or agent) is a :class:`ProsimError`. Its
message is one line that names *where* (file, record index, field or agent) and *what* was expected.
The CLI prints ``str(error)`` and exits with code 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

from os import PathLike


class ProsimError(Exception):
    """Base class for user-facing errors.

    Args:
        message: what was wrong and what was expected.
        path: the offending file, if any.
        record: the record index inside ``path`` (e.g. a TFRecord record), if any.
        field: the offending field (dotted path such as ``agents[3].heading``), if any.
    """

    def __init__(
        self,
        message: str,
        *,
        path: str | PathLike[str] | None = None,
        record: int | None = None,
        field: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.record = record
        self.field = field
        super().__init__(self._format())

    def _format(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.record is not None:
            where.append(f"record {self.record}")
        if self.field is not None:
            where.append(f"field {self.field}")
        text = " ".join(self.message.split())  # always one line
        return f"{', '.join(where)}: {text}" if where else text

    def with_context(
        self, *, path: str | PathLike[str] | None = None, record: int | None = None
    ) -> ProsimError:
        """Return a copy of this error with missing location details filled in."""
        return type(self)(
            self.message,
            path=self.path if self.path is not None else path,
            record=self.record if self.record is not None else record,
            field=self.field,
        )


class SceneValidationError(ProsimError, ValueError):
    """A scene's arrays have the wrong shape, dtype or values (NaN, out of range)."""


class FormatError(ProsimError, ValueError):
    """A file is not in the format it claims, is truncated, or fails a checksum."""


class UnknownFormatError(ProsimError, ValueError):
    """No registered loader recognises a path."""


class UnsafePickleError(ProsimError):
    """A pickle names a global the restricted unpickler does not allow, or builds something it
    refuses: an object dtype, a field outside its item, state on a class, data over the size limits."""


class PromptValidationError(ProsimError, ValueError):
    """A prompt names an unknown agent or tag, or has a bad time or geometry."""


class ConfigError(ProsimError, ValueError):
    """A config has an unknown key or a value of the wrong type."""


class OutputError(ProsimError, OSError):
    """An output file or directory cannot be written (read-only location, full disk, no permission)."""
