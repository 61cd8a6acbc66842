"""The syntax tree of a program: small frozen dataclasses, each with its source position.

Every node has ``line`` and ``column`` (1-based, of its first character), taken from
Lark's propagated positions. Nodes are plain data: they compare by value and hash, so
two parses of the same text are equal.

Expressions: `Number`, `String`, `Name`, `Call` (with `Keyword` arguments), `BinOp`
(``+ - < > <= >=``) and `Neg`. Statements: `Assign` and `ExprStmt`. A `Program` holds
the statements and the source text (for error messages).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Node:
    """Base: a 1-based source position."""

    line: int
    column: int


@dataclasses.dataclass(frozen=True)
class Number(Node):
    value: float
    text: str


@dataclasses.dataclass(frozen=True)
class String(Node):
    value: str


@dataclasses.dataclass(frozen=True)
class Name(Node):
    id: str


@dataclasses.dataclass(frozen=True)
class Keyword(Node):
    name: str
    value: Expr


@dataclasses.dataclass(frozen=True)
class Call(Node):
    func: str
    args: tuple[Expr, ...]
    keywords: tuple[Keyword, ...]


@dataclasses.dataclass(frozen=True)
class BinOp(Node):
    """`left op right`; op in + - < > <= >= (position: the operator)."""

    op: str
    left: Expr
    right: Expr


@dataclasses.dataclass(frozen=True)
class Neg(Node):
    operand: Expr


Expr = Number | String | Name | Call | BinOp | Neg


@dataclasses.dataclass(frozen=True)
class Assign(Node):
    name: str
    value: Expr


@dataclasses.dataclass(frozen=True)
class ExprStmt(Node):
    expr: Expr


Statement = Assign | ExprStmt


@dataclasses.dataclass(frozen=True)
class Program:
    """A parsed program: its statements in order and the text they came from."""

    statements: tuple[Statement, ...]
    source: str = dataclasses.field(compare=False, repr=False)

    def canonical(self) -> str:
        """The program in one spelling, which parses back to itself: a statement a line,
        no comments, calls on one line, numbers as floats (`.5`, `0.50` -> `0.5`), strings
        in single quotes, every `+ - < > <= >=` in parentheses. Two texts that differ only
        in layout, comments, quotes or the spelling of a number have the same canonical
        form; any other difference (an argument, an order, a name) shows in it.

        It is what a stage key hashes (`jaxvl.eval.run.stage_key`), so it keeps all the
        compiled loss depends on, to the bit: the terms' order (their sum's order), the
        numbers' exact values. `jaxvl.llm.normalize.canonical` answers another question,
        whether two programs mean the same (terms sorted, defaults dropped, numbers to six
        digits), and is too coarse for a key."""
        return "\n".join(_statement_text(st) for st in self.statements)


def _quote(value: str) -> str:
    escaped = (value.replace("\\", "\\\\").replace("'", "\\'").replace("\n", "\\n")
               .replace("\t", "\\t"))
    return f"'{escaped}'"


def _expr_text(e: Expr) -> str:
    if isinstance(e, Number):
        return repr(float(e.value))
    if isinstance(e, String):
        return _quote(e.value)
    if isinstance(e, Name):
        return e.id
    if isinstance(e, Call):
        parts = [_expr_text(a) for a in e.args]
        parts += [f"{k.name}={_expr_text(k.value)}" for k in e.keywords]
        return f"{e.func}({', '.join(parts)})"
    if isinstance(e, BinOp):
        return f"({_expr_text(e.left)} {e.op} {_expr_text(e.right)})"
    if isinstance(e, Neg):
        return f"-({_expr_text(e.operand)})"
    raise TypeError(f"not an expression node: {e!r}")


def _statement_text(st: Statement) -> str:
    if isinstance(st, Assign):
        return f"{st.name} = {_expr_text(st.value)}"
    return _expr_text(st.expr)
