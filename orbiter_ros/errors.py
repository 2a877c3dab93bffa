"""Error types shown to users as one clear line (the CLI never prints a traceback for these)."""

from __future__ import annotations


class OrbiterError(Exception):
    """Base class of every error a user can cause with bad input (exit code 2 in the CLI)."""


class DesignError(OrbiterError):
    """An invalid design file: names the file, the field and the reason. A ``field`` in angle brackets (``<file>``,
    ``<--set>``) is not a field of the design: the file itself, or an override's form, and the message says only
    the reason."""

    def __init__(self, field: str, reason: str, source: str | None = None) -> None:
        self.field = field
        self.reason = reason
        self.source = source
        where = f"{source}: " if source else ""
        what = "" if field.startswith("<") else f"invalid design field '{field}': "
        super().__init__(f"{where}{what}{reason}")


class InputDataError(OrbiterError):
    """Bad input data (a CSV column, a bag topic, a sample): names where and why."""


class SolverError(OrbiterError):
    """The solver cannot continue (divergence, penetration, non-finite loads): names time and crank angle."""


def yaml_error_text(e: Exception) -> str:
    """A YAML parser error in one line: what and where (``line L, column C``), not the parser's excerpt."""
    mark = getattr(e, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    return (getattr(e, "problem", None) or " ".join(str(e).split())) + where


def not_text(e: UnicodeDecodeError) -> str:
    """A file that is not UTF-8 text, in one line: which byte (e.g. a binary file given as a CSV or YAML)."""
    return f"not UTF-8 text (byte {e.start} is {e.object[e.start]:#04x})"
