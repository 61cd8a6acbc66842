"""`DSLError`: every problem found in a program, with its kind and source position.

Kinds (`DSLError.kind`):

- ``syntax``: the text does not fit the grammar (Lark's expected tokens, in plain words).
- ``unknown_function``: a call to a name that is not in the function table (with the
  nearest known name as a suggestion: ``requre`` -> ``require``).
- ``unknown_object``: an object description or a bare name that matches nothing
  (the message lists the objects that exist: name, colour, shape).
- ``ambiguous_object``: a singular description that matches several objects.
- ``unknown_tool``: ``sample`` names a tool that does not exist, or a tool is referred
  to in a stage that uses another tool.
- ``type``: an argument of the wrong type (``similar(Obj, Scalar)``), a wrong number of
  arguments, an unknown or repeated keyword.
- ``structure``: a stage without ``sample``/``optimize``, more than three stages, a
  Temporal (``keep``/``require``) outside ``optimize``, a PoseCond (``grasp``/``above``)
  outside ``sample``, a top-level expression that is not a stage.
- ``range``: a fraction outside [0, 1] (``end=1.5``) or ``start > end``.

``str(err)`` reads like a compiler message::

    line 3:9: type error: similar expects (Obj or Goal, Obj or Goal); found similar(Obj, Scalar)
        require(similar('blue', y(max(pcd('box')))))
                ^
"""

from __future__ import annotations

KINDS = (
    "syntax",
    "unknown_function",
    "unknown_object",
    "ambiguous_object",
    "unknown_tool",
    "type",
    "structure",
    "range",
)


class DSLError(Exception):
    """A program error with a kind, a message and a 1-based line and column.

    Attributes:
        kind: one of `KINDS`.
        message: what was found and what was expected, without the position.
        line: 1-based line of the offending text (0 when the error has no position).
        column: 1-based column of the offending text (0 when it has no position).
        source_line: the text of that line ("" when unknown).
    """

    def __init__(self, kind: str, message: str, line: int = 0, column: int = 0,
                 source: str | None = None):
        if kind not in KINDS:
            raise ValueError(f"DSLError kind {kind!r} is unknown; expected one of {KINDS}")
        self.kind = kind
        self.message = message
        self.line = int(line or 0)
        self.column = int(column or 0)
        self.source_line = ""
        if source is not None and self.line > 0:
            lines = source.splitlines()
            if self.line <= len(lines):
                self.source_line = lines[self.line - 1]
        super().__init__(self.__str__())

    def with_source(self, source: str) -> DSLError:
        """The same error with the source line filled in from `source`."""
        return DSLError(self.kind, self.message, self.line, self.column, source)

    def short(self) -> str:
        """One line: `line:col: kind error: message` (for `file:line:col: ...` output)."""
        return f"{self.line}:{self.column}: {self.kind} error: {self.message}"

    def format(self, filename: str) -> str:
        """The compiler-style line `file:line:col: kind error: message`."""
        return f"{filename}:{self.short()}"

    def __str__(self) -> str:
        head = f"line {self.short()}" if self.line else f"{self.kind} error: {self.message}"
        if not self.source_line:
            return head
        return f"{head}\n    {self.source_line}\n    {caret_under(self.source_line, self.column)}"

    def __reduce__(self):
        return (_rebuild, (self.kind, self.message, self.line, self.column, self.source_line))


def caret_under(source_line: str, column: int) -> str:
    """A `^` under column `column` (1-based) of `source_line`: the tabs before it are
    kept, so the caret lines up however wide the terminal draws a tab."""
    pad = source_line[: max(column, 1) - 1]
    return "".join("\t" if c == "\t" else " " for c in pad) + "^"


def _rebuild(kind, message, line, column, source_line):
    err = DSLError(kind, message, line, column)
    err.source_line = source_line
    return err
