"""Text -> `jaxvl.dsl.nodes.Program`, with positions; every failure is a `DSLError`.

The grammar is ``grammar/diffvl.lark`` (one copy in the repository, shipped inside the
package as ``jaxvl/grammar/diffvl.lark``). It is parsed with Lark's LALR(1) parser and
``propagate_positions=True``; a small post-lexer drops newlines inside parentheses so
that calls may span lines while statements still end at a newline. A Transformer with
one method per grammar rule builds the frozen dataclasses of `jaxvl.dsl.nodes`.

Syntax errors carry Lark's expected tokens, renamed to plain words (``a name``, ``')'``,
``end of line``).
"""

from __future__ import annotations

import functools
import math
import pathlib

import lark
from lark import Transformer, v_args
from lark.lexer import Token

from jaxvl.dsl import nodes
from jaxvl.dsl.errors import DSLError

GRAMMAR_FILE = "diffvl.lark"
# Deeper syntax trees are refused (a syntax error) rather than risking Python's recursion
# limit in the tree walks; the paper's programs nest about 8 levels.
MAX_DEPTH = 100

_TOKEN_WORDS = {
    "NAME": "a name",
    "STRING": "a string",
    "NUMBER": "a number",
    "COMPOP": "a comparison (<, >, <=, >=)",
    "ADDOP": "an operator (+, -)",
    "_NL": "end of line",
    "$END": "end of input",
}


def grammar_path() -> pathlib.Path:
    """Where `diffvl.lark` is: inside the installed package first, then the repository.

    Raises:
        FileNotFoundError: when neither copy exists (a broken installation).
    """
    here = pathlib.Path(__file__).resolve().parent
    candidates = [here.parent / "grammar" / GRAMMAR_FILE]
    candidates += [p / "grammar" / GRAMMAR_FILE for p in here.parents]
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(
        f"the DSL grammar {GRAMMAR_FILE} is missing; looked in {[str(c) for c in candidates]}"
    )


class _ParenNewlines:
    """Post-lexer: drop newline tokens while inside parentheses."""

    always_accept = ("_NL",)

    def __init__(self):
        self.depth = 0

    def process(self, stream):
        self.depth = 0
        for tok in stream:
            if tok.type == "LPAR":
                self.depth += 1
            elif tok.type == "RPAR":
                self.depth = max(self.depth - 1, 0)
            elif tok.type == "_NL" and self.depth > 0:
                continue
            yield tok


_POSTLEX = _ParenNewlines()


@functools.lru_cache(maxsize=1)
def _lark() -> lark.Lark:
    return lark.Lark(
        grammar_path().read_text(),
        parser="lalr",
        lexer="contextual",
        postlex=_POSTLEX,
        propagate_positions=True,
        maybe_placeholders=True,
    )


def _pos(meta_or_token) -> tuple[int, int]:
    return int(getattr(meta_or_token, "line", 0) or 0), int(getattr(meta_or_token, "column", 0) or 0)


@v_args(meta=True)
class _ToNodes(Transformer):
    """One method per grammar rule (aliases included)."""

    def start(self, meta, children):
        return tuple(children)

    def assign(self, meta, children):
        name, value = children
        return nodes.Assign(*_pos(name), name=str(name), value=value)

    def expr_stmt(self, meta, children):
        (expr,) = children
        return nodes.ExprStmt(expr.line, expr.column, expr=expr)

    def compare(self, meta, children):
        left, op, right = children
        return nodes.BinOp(*_pos(op), op=str(op), left=left, right=right)

    def binop(self, meta, children):
        left, op, right = children
        return nodes.BinOp(*_pos(op), op=str(op), left=left, right=right)

    def neg(self, meta, children):
        (operand,) = children
        return nodes.Neg(*_pos(meta), operand=operand)

    def call(self, meta, children):
        func, arguments = children
        args, keywords = arguments if arguments is not None else ((), ())
        return nodes.Call(*_pos(func), func=str(func), args=args, keywords=keywords)

    def name(self, meta, children):
        (tok,) = children
        return nodes.Name(*_pos(tok), id=str(tok))

    def string(self, meta, children):
        (tok,) = children
        return nodes.String(*_pos(tok), value=_unquote(str(tok)))

    def number(self, meta, children):
        (tok,) = children
        value = float(tok)
        if not math.isfinite(value):
            raise DSLError("range", f"the number {str(tok)!r} is too large", *_pos(tok))
        return nodes.Number(*_pos(tok), value=value, text=str(tok))

    def arguments(self, meta, children):
        args, keywords = [], []
        for child in children:
            if isinstance(child, nodes.Keyword):
                keywords.append(child)
            else:
                if keywords:
                    raise DSLError(
                        "syntax",
                        "found a positional argument after a keyword argument; "
                        "expected positional arguments first",
                        child.line,
                        child.column,
                    )
                args.append(child)
        return tuple(args), tuple(keywords)

    def keyword(self, meta, children):
        name, value = children
        return nodes.Keyword(*_pos(name), name=str(name), value=value)

    def positional(self, meta, children):
        (value,) = children
        return value


def _unquote(text: str) -> str:
    body = text[1:-1]
    out, i = [], 0
    while i < len(body):
        ch = body[i]
        if ch == "\\" and i + 1 < len(body):
            nxt = body[i + 1]
            out.append({"n": "\n", "t": "\t"}.get(nxt, nxt))
            i += 2
        else:
            out.append(ch)
            i += 1
    return "".join(out)


def _token_word(name: str) -> str:
    if name in _TOKEN_WORDS:
        return _TOKEN_WORDS[name]
    try:
        pattern = _lark().get_terminal(name).pattern
    except KeyError:
        return name
    if isinstance(pattern, lark.lexer.PatternStr):
        return repr(pattern.value)
    return name.lower()


def _expected_words(names) -> str:
    if _POSTLEX.depth > 0:  # newlines are dropped inside parentheses: never expected there
        names = [n for n in names if n != "_NL"]
    words = sorted({_token_word(n) for n in names})
    if not words:
        return "nothing more"
    if len(words) == 1:
        return words[0]
    return ", ".join(words[:-1]) + " or " + words[-1]


def _found_word(tok: Token) -> str:
    if tok.type == "$END":
        return "end of input"
    if tok.type == "_NL":
        return "end of line"
    return repr(str(tok))


def _syntax_error(exc: lark.exceptions.LarkError, text: str) -> DSLError:
    if isinstance(exc, lark.exceptions.UnexpectedCharacters):
        ch = text[exc.pos_in_stream] if 0 <= exc.pos_in_stream < len(text) else "?"
        msg = f"found the character {ch!r}"
        allowed = getattr(exc, "allowed", None)
        if allowed:
            msg += f"; expected {_expected_words(allowed)}"
        if ch in "\"'":
            msg += " (is a string missing its closing quote?)"
        return DSLError("syntax", msg, exc.line, exc.column, text)
    if isinstance(exc, lark.exceptions.UnexpectedToken):
        tok = exc.token
        line, column = _pos(tok)
        if tok.type == "$END":
            lines = text.splitlines() or [""]
            line, column = len(lines), len(lines[-1]) + 1
        elif tok.type == "_NL" and tok.line is not None:
            line, column = tok.line, tok.column
        msg = f"found {_found_word(tok)}; expected {_expected_words(exc.expected)}"
        if tok.type in ("$END", "_NL") and "RPAR" in exc.expected:
            msg += " (is a ')' missing?)"
        before = text[tok.start_pos - 1] if getattr(tok, "start_pos", None) else ""
        if tok.type == "NAME" and before in "\"'" and before:
            # `"pusher, touch("ball")`: the string opened at "pusher ran to the quote
            # before ball, which is read as a name after it
            msg += (f" (a string ends just before it: is a closing {before} missing "
                    f"earlier on the line?)")
        elif tok.type == "NAME" and "RPAR" in exc.expected | {"COMMA"}:
            msg += " (names cannot contain spaces: write blue_rope, or a string 'blue rope')"
        return DSLError("syntax", msg, line, column, text)
    if isinstance(exc, lark.exceptions.UnexpectedEOF):
        lines = text.splitlines() or [""]
        return DSLError(
            "syntax",
            f"found end of input; expected {_expected_words(exc.expected)}",
            len(lines),
            len(lines[-1]) + 1,
            text,
        )
    return DSLError("syntax", str(exc).splitlines()[0], 0, 0, text)


def _check_depth(tree: lark.Tree, text: str) -> None:
    """Raise a syntax DSLError when the tree is deeper than MAX_DEPTH (iterative walk)."""
    stack = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            line, column = _pos(node.meta) if isinstance(node, lark.Tree) else _pos(node)
            raise DSLError("syntax", f"found an expression nested more than {MAX_DEPTH} levels "
                           f"deep (a sum or product of more than {MAX_DEPTH} terms is that "
                           "deep too); expected a flatter program (name parts with "
                           "assignments, e.g. a = x + y, then a + z)", line, column, text)
        if isinstance(node, lark.Tree):
            stack.extend((child, depth + 1) for child in node.children if child is not None)


def parse(text: str) -> nodes.Program:
    """Parse program text into a `Program` (statements with positions).

    Args:
        text: the program source.

    Returns:
        The `Program`.

    Raises:
        DSLError: kind "syntax", at the first offending token, with the expected tokens.
    """
    if not isinstance(text, str):
        raise DSLError("syntax", f"a program is text; found {type(text).__name__}")
    source = text if text.endswith("\n") else text + "\n"
    try:
        tree = _lark().parse(source)
        _check_depth(tree, text)
        statements = _ToNodes().transform(tree)
    except lark.exceptions.VisitError as exc:
        if isinstance(exc.orig_exc, DSLError):
            raise exc.orig_exc.with_source(text) from None
        raise DSLError("syntax", f"cannot read the program: {exc.orig_exc}", 0, 0, text) from None
    except lark.exceptions.LarkError as exc:
        raise _syntax_error(exc, text) from None
    return nodes.Program(statements=statements, source=text)
