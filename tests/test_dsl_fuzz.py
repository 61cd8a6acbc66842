"""Robustness: over random and mutated programs only `DSLError` ever escapes.

Three strategies: arbitrary text over the language's characters, token soups over the
DSL's vocabulary, and mutations (deletions, duplications, swaps, character edits) of the
paper's programs. Every input goes through parse + check; those that check are compiled
too (building the closures, no JAX tracing). About 2,000 examples in the suite; set
JAXVL_FUZZ_EXAMPLES for a longer run, e.g. JAXVL_FUZZ_EXAMPLES=20000.
"""

import os

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_dsl_helpers import obj, scene, shifted
from test_dsl_paper import COMPILES, FAILS

from jaxvl import dsl

N = int(os.environ.get("JAXVL_FUZZ_EXAMPLES", "700"))
SETTINGS = settings(max_examples=N, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

SCENE = scene(obj("blue rope", "blue", "rope", (0.3, 0.05, 0.3), n=12, seed=1),
              obj("mat", "white", "mat", (0.7, 0.03, 0.7), seed=2),
              obj("A", "red", "box", (0.5, 0.1, 0.5), seed=3))
GOAL = shifted(SCENE, (0.05, 0.0, 0.0))
PROGRAMS = [c[1] for c in COMPILES] + [f[1] for f in FAILS]

VOCAB = sorted(dsl.FUNCTIONS) + [
    "(", ")", ",", "=", "<", ">", "<=", ">=", "+", "-", "\n", " ", "#c\n", "a", "b", "A",
    "'blue rope'", '"mat"', "'all'", "'A'", "'gripper'", "'knife'", "'board'", "'nothing'",
    "'left'", "0", "1", "0.5", "1.5", "-1", "1e-3", "1e999", "start", "end", "'", '"',
]
ALPHABET = "abcdeglmnoprstuxyz_AB0123456789.()=,<>+-'\"# \n\t\\"


def _run(text):
    try:
        prog = dsl.parse(text)
        dsl.check(prog, SCENE, GOAL)
        dsl.compile_program(text, SCENE, GOAL)
    except dsl.DSLError as err:
        assert err.kind in dsl.KINDS
        assert isinstance(err.line, int) and isinstance(err.column, int)
        str(err)  # the message renders


@SETTINGS
@given(st.text(alphabet=ALPHABET, max_size=120))
def test_random_text_only_raises_dsl_errors(text):
    _run(text)


@SETTINGS
@given(st.lists(st.sampled_from(VOCAB), max_size=40))
def test_token_soup_only_raises_dsl_errors(tokens):
    _run("".join(tokens))


@st.composite
def mutated(draw):
    text = draw(st.sampled_from(PROGRAMS))
    for _ in range(draw(st.integers(1, 3))):
        n = len(text)
        i = draw(st.integers(0, n))
        j = draw(st.integers(i, min(n, i + 30)))
        op = draw(st.sampled_from(["delete", "duplicate", "insert", "replace", "swap"]))
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        elif op == "insert":
            text = text[:i] + draw(st.sampled_from(VOCAB)) + text[i:]
        elif op == "replace":
            text = text[:i] + draw(st.text(alphabet=ALPHABET, max_size=3)) + text[j:]
        else:
            k = draw(st.integers(0, n))
            a, b = sorted((i, k))
            text = text[:a] + text[b:] + text[a:b] if draw(st.booleans()) else text[b:] + text[:a]
    return text


@SETTINGS
@given(mutated())
def test_mutated_paper_programs_only_raise_dsl_errors(text):
    _run(text)


def test_deep_nesting_and_long_chains_are_errors_not_crashes():
    text = "a = " + "(" * 5000 + "1" + ")" * 5000 + "\n" + "stage(sample('knife'), " \
        "optimize(require(x(com('A')) < a)))"
    assert len(dsl.compile_program(text, SCENE, GOAL).stages) == 1  # parentheses add no depth
    for text in ["a = " + " + ".join(["1"] * 5000),
                 "stage(sample('knife'), optimize(" + "and(" * 400 + "away()" + ")" * 400 + "))"]:
        try:
            dsl.compile_program(text, SCENE, GOAL)
        except dsl.DSLError as err:
            assert err.kind == "syntax" and "nested" in err.message
        else:
            raise AssertionError("a 5000-deep program compiled")
