"""Canonical forms of programs, to decide whether two programs say the same thing.

Two programs that differ only in ways the DSL gives no meaning to should compare equal:
layout, comments, quote style, the order of the terms of `optimize` and `and` (summed)
and of the pose conditions of `sample`, variables versus the expressions they name,
default keyword values, and the DSL's documented coercions and aliases. `canonical(text)`
rewrites a program to one string under these rules:

- assignments are inlined: `rope = get("rope")` then `touch(rope)` is `touch("rope")`;
- `get("desc")` is the string "desc" (a string naming an object where an Obj is
  expected means get(string)); strings are lower-cased with spaces collapsed;
- `a < b`, `a > b`, `a <= b`, `a >= b` are `lt`, `gt`, `le`, `ge`;
- `uppart` is `toppart`; tool names `rolling_pin` / `double_pushers` take their spaced form;
- `keep(c, start=0, end=1)` drops the defaults (positional `start`, `end` become
  keywords); so does `require(c, end=1)`; keywords are sorted;
- numbers print with 6 significant digits (`1` is `1.0` is `1.00`);
- the arguments of `optimize` and `and`, and the pose conditions of `sample` after the
  tool, are sorted by their canonical text.

`tokens(text)` is the lighter comparison: the token stream without comments and layout,
strings re-quoted. This module has its own small parser (the grammar of
`DSL_REFERENCE.md`), independent of `jaxvl.dsl`, so that it can normalise the output of
any version of the DSL; validity is the DSL's business.
"""

from __future__ import annotations

import re

_TOKEN = re.compile(
    r"""
    (?P<ws>[ \t\f\r]+|\\\r?\n)
  | (?P<comment>\#[^\n]*)
  | (?P<nl>\n)
  | (?P<number>(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<string>"(?:[^"\\\n]|\\.)*"|'(?:[^'\\\n]|\\.)*')
  | (?P<op><=|>=|<|>|\+|-|=|\(|\)|,)
    """,
    re.VERBOSE,
)
_COMPARE = {"<": "lt", ">": "gt", "<=": "le", ">=": "ge"}
_FUNCTION_ALIASES = {"uppart": "toppart"}
_TOOL_ALIASES = {"rolling_pin": "rolling pin", "double_pushers": "double pushers"}
_COMMUTATIVE = {"optimize", "and"}
_DEFAULTS = {"keep": (("start", 0.0), ("end", 1.0)), "require": (("end", 1.0),)}


class NormalizeError(ValueError):
    """The text is not a program of the DSL's grammar (says where)."""


def _lex(text: str) -> list[tuple[str, str, int]]:
    """(kind, text, line) tokens; newlines inside parentheses are dropped."""
    out = []
    depth = 0
    line = 1
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise NormalizeError(f"line {line}: unexpected character {text[pos]!r}")
        kind, value = m.lastgroup, m.group()
        pos = m.end()
        if kind == "nl":
            if depth == 0:
                out.append(("nl", "\n", line))
            line += 1
            continue
        if kind in ("ws", "comment"):
            line += value.count("\n")
            continue
        if value == "(":
            depth += 1
        elif value == ")":
            depth = max(depth - 1, 0)
        out.append((kind, value, line))
    out.append(("nl", "\n", line))
    return out


def _unquote(s: str) -> str:
    body = s[1:-1]
    return re.sub(r"\\(.)", r"\1", body)


class _Parser:
    """Recursive descent over the tokens; nodes are tuples."""

    def __init__(self, tokens):
        self.toks = tokens
        self.i = 0

    def peek(self, k: int = 0):
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def take(self, value: str | None = None, kind: str | None = None):
        tok = self.peek()
        if (value is not None and tok[1] != value) or (kind is not None and tok[0] != kind):
            want = value or kind
            raise NormalizeError(f"line {tok[2]}: expected {want!r}, found {tok[1]!r}")
        self.i += 1
        return tok

    def program(self):
        statements = []
        while self.i < len(self.toks):
            if self.peek()[0] == "nl":
                self.i += 1
                continue
            if self.peek()[0] == "name" and self.peek(1)[1] == "=":
                name = self.take(kind="name")[1]
                self.take("=")
                statements.append(("assign", name, self.expr()))
            else:
                statements.append(("expr", self.expr()))
            self.take(kind="nl")
        return statements

    def expr(self):
        left = self.sum()
        if self.peek()[1] in _COMPARE:
            op = self.take()[1]
            return ("call", _COMPARE[op], (left, self.sum()), ())
        return left

    def sum(self):
        node = self.unary()
        while self.peek()[1] in ("+", "-"):
            op = self.take()[1]
            node = ("bin", op, node, self.unary())
        return node

    def unary(self):
        if self.peek()[1] == "-":
            self.take("-")
            return ("neg", self.unary())
        return self.atom()

    def atom(self):
        kind, value, line = self.peek()
        if kind == "name":
            self.i += 1
            if self.peek()[1] == "(":
                return self.call(value)
            return ("name", value)
        if kind == "string":
            self.i += 1
            return ("str", _unquote(value))
        if kind == "number":
            self.i += 1
            return ("num", float(value))
        if value == "(":
            self.take("(")
            node = self.expr()
            self.take(")")
            return node
        raise NormalizeError(f"line {line}: expected an expression, found {value!r}")

    def call(self, name):
        self.take("(")
        args, kwargs = [], []
        while self.peek()[1] != ")":
            if self.peek()[0] == "name" and self.peek(1)[1] == "=":
                key = self.take(kind="name")[1]
                self.take("=")
                kwargs.append((key, self.expr()))
            else:
                args.append(self.expr())
            if self.peek()[1] != ")":
                self.take(",")
        self.take(")")
        return ("call", name, tuple(args), tuple(kwargs))


def _norm_string(s: str) -> str:
    return " ".join(s.lower().split())


def _fmt(node) -> str:
    kind = node[0]
    if kind == "str":
        return repr(node[1])
    if kind == "num":
        return format(node[1], ".6g")
    if kind == "name":
        return node[1]
    if kind == "neg":
        return f"-({_fmt(node[1])})"
    if kind == "bin":
        return f"({_fmt(node[2])} {node[1]} {_fmt(node[3])})"
    _, name, args, kwargs = node
    parts = [_fmt(a) for a in args] + [f"{k}={_fmt(v)}" for k, v in kwargs]
    return f"{name}({', '.join(parts)})"


def _canon(node, env: dict):
    kind = node[0]
    if kind == "name":
        return env.get(node[1], node)
    if kind == "str":
        return ("str", _norm_string(node[1]))
    if kind == "num":
        return node
    if kind == "neg":
        inner = _canon(node[1], env)
        if inner[0] == "num":
            return ("num", -inner[1])
        return ("neg", inner)
    if kind == "bin":
        return ("bin", node[1], _canon(node[2], env), _canon(node[3], env))
    _, name, args, kwargs = node
    name = _FUNCTION_ALIASES.get(name, name)
    args = [_canon(a, env) for a in args]
    kw = {k: _canon(v, env) for k, v in kwargs}
    if name == "get" and len(args) == 1 and not kw and args[0][0] == "str":
        return args[0]
    if name in _DEFAULTS:
        names = [k for k, _ in _DEFAULTS[name]]
        extra = args[1 : 1 + len(names)]
        for key, value in zip(names, extra):
            kw.setdefault(key, value)
        args = args[:1] + args[1 + len(extra) :]
        for key, default in _DEFAULTS[name]:
            if key in kw and kw[key] == ("num", default):
                del kw[key]
    if name == "sample" and args:
        tool = args[0]
        if tool[0] == "str":
            tool = ("str", _TOOL_ALIASES.get(tool[1].replace(" ", "_"), tool[1]))
        args = [tool] + sorted(args[1:], key=_fmt)
    elif name in _COMMUTATIVE:
        args = sorted(args, key=_fmt)
    return ("call", name, tuple(args), tuple(sorted(kw.items())))


def canonical(text: str) -> str:
    """The canonical form of a program: one line per top-level expression.

    Raises:
        NormalizeError: the text does not fit the DSL's grammar.
    """
    env: dict = {}
    lines = []
    for statement in _Parser(_lex(text)).program():
        if statement[0] == "assign":
            env[statement[1]] = _canon(statement[2], env)
        else:
            lines.append(_fmt(_canon(statement[1], env)))
    return "\n".join(lines)


def tokens(text: str) -> list[str]:
    """The token stream of a program without comments and layout; strings double-quoted.

    Raises:
        NormalizeError: a character that starts no token.
    """
    out = []
    for kind, value, _ in _lex(text):
        if kind == "nl":
            if out and out[-1] != "\n":
                out.append("\n")
        elif kind == "string":
            out.append('"' + _unquote(value) + '"')
        else:
            out.append(value)
    while out and out[-1] == "\n":
        out.pop()
    # A trailing comma before ')' is allowed by the grammar and means nothing.
    return [
        t for i, t in enumerate(out) if not (t == "," and i + 1 < len(out) and out[i + 1] == ")")
    ]


def same_program(a: str, b: str) -> bool:
    """Whether two programs have the same canonical form (False if either does not parse)."""
    try:
        return canonical(a) == canonical(b)
    except NormalizeError:
        return False
