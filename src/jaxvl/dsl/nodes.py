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
