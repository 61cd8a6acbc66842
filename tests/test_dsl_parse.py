"""Grammar and parser: every construct, positions on every node, syntax errors, no eval."""

import pathlib
import re

import pytest

from jaxvl.dsl import DSLError, nodes, parse
from jaxvl.dsl.parser import grammar_path

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "jaxvl" / "dsl"


def _expr(text):
    (st,) = parse(text).statements
    return st.expr if isinstance(st, nodes.ExprStmt) else st.value


def test_grammar_is_found_in_the_package_and_is_the_repository_copy():
    path = grammar_path()
    assert path.name == "diffvl.lark"
    assert path.parent.name == "grammar"
    repo_copy = pathlib.Path(__file__).resolve().parents[1] / "grammar" / "diffvl.lark"
    assert path.resolve() == repo_copy.resolve()  # one copy: the package path links to it
    assert (SRC.parent / "grammar" / "diffvl.lark").is_file()


def test_statements_assignment_and_expression():
    prog = parse("a = get('x')\nstage(a, b)\n")
    a, b = prog.statements
    assert isinstance(a, nodes.Assign) and a.name == "a" and (a.line, a.column) == (1, 1)
    assert isinstance(a.value, nodes.Call) and a.value.func == "get"
    assert isinstance(b, nodes.ExprStmt) and (b.line, b.column) == (2, 1)
    assert [x.id for x in b.expr.args] == ["a", "b"]


def test_calls_positional_keyword_trailing_comma_and_multiline():
    e = _expr("keep(\n  touch(a),  # a comment\n  start=0.25,\n  end=1,\n)")
    assert e.func == "keep" and len(e.args) == 1
    assert [(k.name, k.value.value) for k in e.keywords] == [("start", 0.25), ("end", 1.0)]
    assert (e.keywords[0].line, e.keywords[0].column) == (3, 3)
    assert _expr("away()").args == () and _expr("away()").keywords == ()


def test_strings_both_quotes_and_escapes():
    assert _expr("'blue rope'").value == "blue rope"
    assert _expr('"it\'s"').value == "it's"
    assert _expr(r"'a\'b'").value == "a'b"


@pytest.mark.parametrize("text,value", [("1", 1.0), ("0.5", 0.5), (".5", 0.5), ("1e-3", 1e-3),
                                        ("2.5E+2", 250.0), ("3.", 3.0)])
def test_numbers(text, value):
    assert _expr(text).value == value


def test_precedence_comparison_sum_unary():
    e = _expr("x(a) + 0.1 - -2 < y(b)")
    assert isinstance(e, nodes.BinOp) and e.op == "<"
    left = e.left
    assert left.op == "-" and isinstance(left.right, nodes.Neg)
    assert left.left.op == "+" and left.left.right.value == 0.1
    assert _expr("(a + b)").op == "+"
    for op in ("<", ">", "<=", ">="):
        assert _expr(f"a {op} b").op == op


def test_positions_on_every_node():
    text = "s = stage(\n    sample('gripper', grasp(a)),\n    optimize(keep(x(com(a)) > 0.1)))"
    prog = parse(text)
    lines = text.splitlines()
    seen = 0

    def visit(n):
        nonlocal seen
        assert n.line >= 1 and n.column >= 1
        seen += 1
        for child in (getattr(n, "args", ()) + getattr(n, "keywords", ())):
            visit(child)
        for attr in ("left", "right", "operand", "value"):
            if isinstance(getattr(n, attr, None), nodes.Node):
                visit(getattr(n, attr))

    visit(prog.statements[0].value)
    assert seen == 12
    grasp = prog.statements[0].value.args[0].args[1]
    assert lines[grasp.line - 1][grasp.column - 1:].startswith("grasp(")
    cmp = prog.statements[0].value.args[1].args[0].args[0]
    assert lines[cmp.line - 1][cmp.column - 1] == ">"  # a BinOp sits at its operator


def test_comments_and_blank_lines():
    prog = parse("# header\n\n  \na = get('x')  # tail\n# end")
    assert len(prog.statements) == 1 and prog.statements[0].line == 4


def test_same_text_parses_to_equal_trees():
    text = "stage(sample('knife'), optimize(require(away())))"
    assert parse(text) == parse(text)


@pytest.mark.parametrize(
    "text,line,column,found,expected",
    [
        ("a = (b", 1, 7, "end of input", "')'"),
        ("stage(sample('g', grasp(frontend(blue rope))))", 1, 39, "'rope'", "')'"),
        ("a = b < c < d", 1, 11, "'<'", "end of line"),
        ("x = 'abc", 1, 5, "\"'\"", "a string"),
        ("a = @", 1, 5, "'@'", "a name"),
        ("f(a,, b)", 1, 5, "','", "a name"),
        ("a =\nb", 1, 4, "end of line", "a number"),
        ("stage(\n  sample('knife')\n  optimize())", 3, 3, "'optimize'", "','"),
    ],
)
def test_syntax_errors_position_found_expected(text, line, column, found, expected):
    with pytest.raises(DSLError) as info:
        parse(text)
    err = info.value
    assert err.kind == "syntax"
    assert (err.line, err.column) == (line, column), str(err)
    assert f"found {found}" in err.message or f"character {found}" in err.message, err.message
    assert expected in err.message.split("expected", 1)[1], err.message
    shown = str(err).splitlines()
    assert shown[0].startswith(f"line {line}:{column}: syntax error")
    assert shown[1].strip() == text.splitlines()[line - 1].strip()
    assert shown[2].index("^") - 4 == column - 1  # the caret under the offending column


def test_syntax_error_expected_tokens_are_readable_names():
    with pytest.raises(DSLError) as info:
        parse("a = get('x'")
    msg = info.value.message
    assert "RPAR" not in msg and "$END" not in msg and "_NL" not in msg
    assert "')'" in msg and "missing" in msg


def test_positional_after_keyword_is_a_syntax_error():
    with pytest.raises(DSLError) as info:
        parse("keep(end=1, touch(a))")
    assert info.value.kind == "syntax" and (info.value.line, info.value.column) == (1, 13)


def test_non_text_input():
    with pytest.raises(DSLError) as info:
        parse(b"stage()")
    assert info.value.kind == "syntax"


def test_no_exec_or_eval_in_the_package():
    calls = re.compile(r"(?<![\w.])(exec|eval|compile)\s*\(|__import__|importlib")
    for path in SRC.rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            assert not calls.search(code), f"{path.name}:{i}: {line.strip()}"


def test_too_deep_a_program_is_a_syntax_error_and_assignments_are_the_way_out():
    """Past MAX_DEPTH the parser refuses (before any recursive walk could hit Python's
    recursion limit): calls nested too deep, and a sum of more terms than that (its
    tree is one level per term). The same terms split over assignments parse."""
    from jaxvl.dsl.parser import MAX_DEPTH

    term = "l2(com(get('a')), com(goal('a')))"
    wrap = "stage(sample('pusher'), optimize(require({})))"
    n = MAX_DEPTH + 20
    for body in (" + ".join([term] * n), "min(" * n + term + ")" * n):
        with pytest.raises(DSLError, match=rf"nested more than {MAX_DEPTH} levels deep") as e:
            parse(wrap.format(body))
        assert e.value.kind == "syntax" and "assignments" in e.value.message
    half = " + ".join([term] * (n // 2))
    prog = parse(f"p = {half}\nq = {half}\n" + wrap.format("p + q"))
    assert len(prog.statements) == 3


def test_an_unclosed_string_is_said_to_be_one():
    """`"pusher, touch("ball")`: the string runs to the quote before ball, so the parser
    sees a name after a string. The hint says a quote is missing (it said that names
    cannot contain spaces)."""
    with pytest.raises(DSLError) as info:
        parse('stage(sample("pusher, touch("ball")))')
    assert "closing \" missing" in info.value.message and "spaces" not in info.value.message
    with pytest.raises(DSLError) as info:  # a real space in a name keeps its own hint
        parse("stage(sample(blue rope))")
    assert "names cannot contain spaces" in info.value.message


def test_the_caret_keeps_the_tabs_before_it():
    """A tab-indented line: the caret line copies the tabs, so it lands under the error
    however wide a tab is drawn (spaces put it under another token)."""
    text = "stage(\n\tsample('knife'),\n\toptimize(requre(away())))"
    with pytest.raises(DSLError) as info:
        from jaxvl.dsl import check
        from jaxvl.scene import Scene

        check(parse(text), Scene([]))
    src, caret = str(info.value).splitlines()[1:3]
    assert src == "    \toptimize(requre(away())))"
    assert caret == "    \t" + " " * len("optimize(") + "^"


def _shape(node):
    """A tree without its source positions (what the canonical form must keep)."""
    import dataclasses

    if isinstance(node, tuple):
        return tuple(_shape(n) for n in node)
    if dataclasses.is_dataclass(node):
        return (type(node).__name__,) + tuple(
            _shape(getattr(node, f.name)) for f in dataclasses.fields(node)
            if f.name not in ("line", "column", "source", "text"))
    return node


def test_the_canonical_form_parses_back_to_the_same_tree_and_ignores_layout():
    """`Program.canonical` is what a stage key hashes: layout, comments, quotes and a
    number's spelling leave it as it is; an argument, a name or an operator change it; it
    parses back to the same tree (without positions), and to itself, for every program of
    the task set and for every construct of the grammar."""
    import json

    text = ("c = get('red cube')  # the cube\n"
            "stage(sample('pusher', touch(c)),\n"
            "      optimize(keep(touch(c), end=0.5),\n"
            "               require(similar(c, goal('red cube'))), keep(pitch() > -1.4 + 2),\n"
            "               keep(x(com(c)) - 1e-2 <= .3, weight=2)))\n")
    same = ('\n# laid out anew\nc = get("red cube")\nstage(sample("pusher", touch(c)), '
            'optimize(keep(touch(c), end=.50), require(similar(c, goal("red cube"))), '
            'keep(pitch() > -1.40 + 2.0), keep(x(com(c)) - 0.01 <= 0.3, weight=2.0,),),)\n')
    canon = parse(text).canonical()
    assert parse(same).canonical() == canon
    assert "\n" not in canon.split("\n", 1)[1] and "#" not in canon
    for other in (text.replace("end=0.5", "end=0.6"), text.replace("'pusher'", "'board'"),
                  text.replace("<=", "<"), text.replace("c = get", "d = get"),
                  text.replace("-1.4 + 2", "-(1.4 + 2)")):
        assert parse(other).canonical() != canon, other
    for t in (text, "x = get('it\\'s \\\\ a \"b\"\\n')\n"):
        p = parse(t)
        assert _shape(parse(p.canonical()).statements) == _shape(p.statements)
        assert parse(p.canonical()).canonical() == p.canonical()
    tasks = pathlib.Path(__file__).resolve().parents[1] / "dataset" / "tasks"
    programs = [st["program"] for f in sorted(tasks.glob("*/task.json"))
                for st in json.loads(f.read_text())["stages"]]
    assert len(programs) >= 50
    for prog in programs:
        p = parse(prog)
        assert _shape(parse(p.canonical()).statements) == _shape(p.statements), prog
