"""jaxvl.llm with no network: the real Anthropic SDK over a mock HTTP transport.

Every request goes through `anthropic.Anthropic(http_client=Client(transport=
MockTransport(handler)))`, so the SDK's request building, response parsing, retries and
exceptions are the real ones; the handler serves recorded Messages-API responses from
tests/data/llm/ and records each request body. The SDK's backoff is made tiny: 429s carry
`retry-after-ms: 1` (as the API may send), and the base delay is patched for timeouts.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import anthropic
import numpy as np
import pytest

try:  # the SDK's HTTP library: anthropic 2.x ships on httpx2, older releases on httpx
    import httpx2 as httpx
except ImportError:  # pragma: no cover - depends on the installed SDK
    import httpx

from jaxvl.llm import (
    PROMPT_VERSION,
    APIKeyError,
    LLMTransportError,
    ResponseCache,
    TranslationError,
    extract_program,
    load_prompt,
    request_key,
    translate,
)
from jaxvl.llm.normalize import NormalizeError, canonical, same_program, tokens
from jaxvl.llm.prompt import PromptFileError, parse_prompt_file

DATA = Path(__file__).parent / "data" / "llm"
REPO = Path(__file__).resolve().parents[1]


def recorded(name: str) -> dict:
    return json.loads((DATA / f"{name}.json").read_text())


def answer_text(name: str) -> str:
    return "".join(b["text"] for b in recorded(name)["content"] if b["type"] == "text")


class FakeAPI:
    """An HTTP handler serving a script of responses and recording the request bodies.

    Each script item is a recorded response name (200), a `(status, name)` pair, or an
    exception class to raise from the transport (e.g. `httpx.ReadTimeout`).
    """

    def __init__(self, *script, repeat_last: bool = False):
        self.script = list(script)
        self.repeat_last = repeat_last
        self.requests: list[dict] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(json.loads(request.content))
        if not self.script:
            raise AssertionError(f"unexpected request #{len(self.requests)}")
        item = (
            self.script[0] if (self.repeat_last and len(self.script) == 1) else self.script.pop(0)
        )
        if isinstance(item, type) and issubclass(item, Exception):
            raise item("simulated transport failure", request=request)
        status, name = (200, item) if isinstance(item, str) else item
        headers = {"request-id": f"req_{len(self.requests)}"}
        if status == 429:
            headers["retry-after-ms"] = "1"
        return httpx.Response(status, json=recorded(name), headers=headers)

    def client(self, max_retries: int = 0) -> anthropic.Anthropic:
        return anthropic.Anthropic(
            api_key="test",
            http_client=httpx.Client(transport=httpx.MockTransport(self)),
            max_retries=max_retries,
        )

    def user_turns(self, k: int) -> list[str]:
        return [m["content"] for m in self.requests[k]["messages"] if m["role"] == "user"]


@pytest.fixture(autouse=True)
def _offline(monkeypatch, tmp_path):
    """No real credentials, model or cache leak into a test; the SDK's backoff is tiny."""
    for var in (
        "ANTHROPIC_API_KEY",
        "ANTHROPIC_AUTH_TOKEN",
        "ANTHROPIC_PROFILE",
        "ANTHROPIC_IDENTITY_TOKEN",
        "ANTHROPIC_IDENTITY_TOKEN_FILE",
        "ANTHROPIC_BASE_URL",
        "JAXVL_MODEL",
    ):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("ANTHROPIC_CONFIG_DIR", str(tmp_path / "anthropic-config"))
    monkeypatch.setenv("JAXVL_CACHE_DIR", str(tmp_path / "default-cache"))
    import anthropic._base_client as base_client

    # 0.5 s doubling per retry in the SDK; 1 ms keeps the retry tests fast.
    monkeypatch.setattr(base_client, "INITIAL_RETRY_DELAY", 0.001)


# --- prompt ------------------------------------------------------------------------------


def test_prompt_file_is_versioned_and_complete():
    t = load_prompt()
    assert t.version == PROMPT_VERSION
    functions = [
        "get",
        "goal",
        "others",
        "others_goals",
        "leftpart",
        "frontend",
        "pcd",
        "com",
        "min",
        "max",
        "l2",
        "lt",
        "gt",
        "similar",
        "touch",
        "away",
        "fix_place",
        "fix_shape",
        "no_break",
        "roll",
        "pitch",
        "yaw",
        "vertical",
        "horizontal",
        "and",
        "keep",
        "require",
        "grasp",
        "above",
        "sample",
        "optimize",
        "stage",
    ]
    for f in functions:
        assert f"- {f}(" in t.system or f", {f}(" in t.system, f"prompt does not define {f}"
    msg = t.user_message("Objects (1):\n1. 'rope': a blue rope", "grasp the rope")
    assert "1. 'rope': a blue rope" in msg and "Instruction: grasp the rope" in msg
    assert "```dsl" in t.system  # asks for a fenced block
    fix = t.repair_message("stage(", "Error (syntax) at line 1")
    assert "stage(" in fix and "Error (syntax) at line 1" in fix


def test_prompt_examples_parse_with_the_dsl():
    from jaxvl import dsl

    t = load_prompt()
    blocks = t.system.split("```dsl\n")[1:]
    programs = [b.split("```")[0] for b in blocks if "stage(" in b.split("```")[0]]
    assert len(programs) >= 6
    for p in programs:
        dsl.parse(p)


_OBJECT_LINE = re.compile(
    r"^\d+\. '(?P<name>[^']+)': a (?P<color>\w+) (?P<shape>\w+) of (?P<material>\w+), "
    r"(?P<w>[\d.]+) wide x (?P<h>[\d.]+) tall x (?P<d>[\d.]+) deep, "
    r"centred at \((?P<x>[\d.]+), (?P<y>[\d.]+), (?P<z>[\d.]+)\)"
)


def _example_scene(description: str):
    """A scene of boxes with the names, colours, shapes and places of a prompt example."""
    from jaxvl import scene as S

    objects = []
    for line in description.splitlines():
        m = _OBJECT_LINE.match(line)
        if m:
            size = tuple(float(m[k]) for k in "whd")
            centre = tuple(float(m[k]) for k in "xyz")
            o = S.box(
                m["name"], centre, size, color=m["color"], material=m["material"], density=2e5
            )
            objects.append(o.replace(shape=m["shape"]))
    assert objects, description
    return S.Scene(objects)


def test_prompt_examples_check_against_their_scenes():
    """The few-shot programs are valid for the scenes shown with them (the real checker)."""
    from jaxvl import dsl

    examples = load_prompt().system.split("\nScene:\n")[1:]
    assert len(examples) >= 6
    for ex in examples:
        description, rest = ex.split("\nInstruction:", 1)
        program = rest.split("```dsl\n", 1)[1].split("```", 1)[0]
        scene = _example_scene(description)
        dsl.check(dsl.parse(program), scene, scene)


def test_prompt_names_every_dsl_function():
    from jaxvl.dsl.checker import FUNCTIONS

    system = load_prompt().system
    missing = [f for f in FUNCTIONS if f != "uppart" and not re.search(rf"\b{f}\(", system)]
    assert missing == []


def test_prompt_file_errors_name_the_problem():
    with pytest.raises(PromptFileError, match="line 1"):
        parse_prompt_file("=== system ===\nx")
    with pytest.raises(PromptFileError, match="missing section"):
        parse_prompt_file("prompt-version: v\n=== system ===\nx")
    bad = (
        "prompt-version: v\n=== system ===\nx\n=== user ===\n$scene\n=== repair ===\n"
        "$program $error\n=== no_program ===\n$problem"
    )
    with pytest.raises(PromptFileError, match="placeholders"):
        parse_prompt_file(bad)


# --- extraction ---------------------------------------------------------------------------

PROG = 'stage(sample("gripper", grasp("rope")), optimize(keep(touch("rope"))))'


@pytest.mark.parametrize(
    "answer",
    [
        f"```dsl\n{PROG}\n```",
        f"Sure! Here it is:\n\n```python\n{PROG}\n```\nThis grasps the rope.",
        f"```\n{PROG}\n```",
        f"~~~dsl\n{PROG}\n~~~",
        f"Draft:\n```dsl\nrope = 1\n```\nFinal:\n```dsl\n{PROG}\n```",
        f"```dsl\n{PROG}\n```\nwhere `touch` means:\n```\ntouch(o)\n```",
        f"Program:\n{PROG}\nThat is all.",
        f"```dsl\n{PROG}",  # cut off before the closing fence
    ],
)
def test_extract_program_tolerates_fences_and_prose(answer):
    assert extract_program(answer) == PROG


def test_extract_program_none_without_program():
    assert extract_program("") is None
    assert extract_program("I would grasp the rope and pull it.") is None


# --- translate: the repair loop ------------------------------------------------------------


def test_good_program_first_try(tmp_path):
    api = FakeAPI("good_rope")
    t = translate(
        "grasp the front of the rope and deform it",
        None,
        client=api.client(),
        cache_dir=tmp_path,
        description="Objects (1):\n1. 'rope': a blue rope",
    )
    assert t.program == extract_program(answer_text("good_rope"))
    assert len(api.requests) == 1 and t.n_attempts == 1 and t.attempts[0].ok
    req = api.requests[0]
    assert req["model"] == "claude-sonnet-5-5" and req["max_tokens"] > 0
    (system,) = req["system"]
    assert system["cache_control"] == {"type": "ephemeral"} and "grasp(o)" in system["text"]
    assert req["messages"] == [{"role": "user", "content": req["messages"][0]["content"]}]
    assert "1. 'rope': a blue rope" in req["messages"][0]["content"]
    assert "grasp the front of the rope" in req["messages"][0]["content"]


def test_one_repair_carries_program_and_syntax_error(tmp_path):
    api = FakeAPI("bad_syntax_rope", "good_rope")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    assert t.n_attempts == 2 and len(api.requests) == 2
    first = t.attempts[0]
    assert first.error_kind == "syntax" and first.line == 7 and first.column == 6
    assert "expected ')'" in first.error
    second = api.requests[1]["messages"]
    assert [m["role"] for m in second] == ["user", "assistant", "user"]
    assert second[1]["content"] == answer_text("bad_syntax_rope").strip()
    repair = second[2]["content"]
    assert first.program in repair  # the failed program
    assert "Error (syntax) at line 7, column 6" in repair and "expected ')'" in repair
    assert "fix" in repair.lower()


def test_validator_is_injectable(tmp_path):
    seen = []

    class NameError_(ValueError):
        kind, line, column = "unknown_function", 5, 9

    def validate(program, scene, goal_scene):
        seen.append(program)
        if "requre" in program:
            raise NameError_("unknown function 'requre'; did you mean 'require'?")
        return "checked"

    api = FakeAPI("bad_function_rope", "good_rope")
    t = translate(
        "deform the rope", None, client=api.client(), cache_dir=tmp_path, validate=validate
    )
    assert len(seen) == 2 and t.checked == "checked"
    repair = api.user_turns(1)[-1]
    assert "did you mean 'require'" in repair and "   5 |         requre(" in repair


def test_never_parses_raises_with_every_attempt(tmp_path):
    api = FakeAPI("bad_syntax_rope", repeat_last=True)
    with pytest.raises(TranslationError) as info:
        translate("deform the rope", None, client=api.client(), cache_dir=tmp_path, max_attempts=3)
    e = info.value
    assert e.reason == "max_attempts" and len(e.attempts) == 3 and len(api.requests) == 3
    for a in e.attempts:
        assert a.answer == answer_text("bad_syntax_rope")
        assert a.program and a.error_kind == "syntax" and "line 7:6" in a.error
    assert "after 3 attempt(s)" in str(e) and "attempt 3:" in str(e)
    # The conversation grows by one answer and one repair per failed attempt.
    assert [len(r["messages"]) for r in api.requests] == [1, 3, 5]


def test_time_limit_stops_the_loop(tmp_path, monkeypatch):
    import jaxvl.llm.translation as tr

    clock = iter(range(0, 10_000, 50))  # every reading of the clock advances 50 s

    class FakeTime:
        @staticmethod
        def monotonic():
            return float(next(clock))

    monkeypatch.setattr(tr, "time", FakeTime)
    api = FakeAPI("bad_syntax_rope", repeat_last=True)
    with pytest.raises(TranslationError) as info:
        translate(
            "deform the rope",
            None,
            client=api.client(),
            cache_dir=tmp_path,
            max_attempts=10,
            time_limit_s=120,
        )
    assert info.value.reason == "time_limit" and 1 <= len(info.value.attempts) < 10
    assert "time limit" in str(info.value)


def test_refusal_and_empty_are_failed_attempts_then_resampled(tmp_path):
    api = FakeAPI("refusal", "empty", "prose_only", "good_rope")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    kinds = [a.error_kind for a in t.attempts]
    assert kinds == ["refusal", "empty", "no_program", None]
    assert "refus" in t.attempts[0].error and "empty" in t.attempts[1].error
    # Refused and empty answers add no turn (an assistant turn needs content): re-asked.
    assert api.requests[0]["messages"] == api.requests[1]["messages"] == api.requests[2]["messages"]
    last = api.requests[3]["messages"]
    assert [m["role"] for m in last] == ["user", "assistant", "user"]
    assert "could not take a program" in last[2]["content"]


def test_truncated_answer_is_repaired_with_a_note(tmp_path):
    api = FakeAPI("truncated", "good_rope")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    first = t.attempts[0]
    assert first.stop_reason == "max_tokens" and first.error_kind == "syntax"
    assert first.program.endswith('goal("ro')  # the unclosed fence ran to the end
    assert "cut off at the token limit" in api.user_turns(1)[-1]


def test_two_programs_in_one_answer_are_sent_back_not_guessed(tmp_path):
    """A draft and its fix (or one block per stage) read alike; taking the tagged first
    block kept the draft, taking the last could drop a stage. The answer is sent back."""
    api = FakeAPI("two_blocks_rope", "good_rope")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    first = t.attempts[0]
    assert first.error_kind == "several_programs" and "2 code blocks" in first.error
    assert "2 code blocks that call stage" in api.user_turns(1)[-1]
    assert t.attempts[1].ok and t.program == extract_program(answer_text("good_rope"))


def test_a_cut_off_answer_is_not_taken_even_when_it_checks(tmp_path):
    """stop_reason max_tokens: the program in it checks, but an answer cut off may have
    lost its end (a stage, a term); it is asked again, not taken."""
    api = FakeAPI("cut_after_program_rope", "good_rope")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    first = t.attempts[0]
    assert first.stop_reason == "max_tokens" and first.error_kind == "truncated"
    assert first.program is not None and "cut off" in first.error
    assert "cut off at the token limit" in api.user_turns(1)[-1]
    assert t.n_attempts == 2 and t.attempts[1].ok


def test_a_failed_translation_from_the_cache_says_how_to_ask_anew(tmp_path):
    api = FakeAPI("bad_syntax_rope", repeat_last=True)
    with pytest.raises(TranslationError):
        translate("deform the rope", None, client=api.client(), cache_dir=tmp_path,
                  max_attempts=2)
    n = len(api.requests)
    with pytest.raises(TranslationError) as info:  # the same two answers, from the cache
        translate("deform the rope", None, client=api.client(), cache_dir=tmp_path,
                  max_attempts=2)
    assert len(api.requests) == n
    assert "2 of the 2 answers came from the response cache" in str(info.value)
    assert "--no-cache" in str(info.value)


def test_a_request_failing_past_the_time_limit_ends_as_the_time_limit(tmp_path, monkeypatch):
    """The SDK's retries of one request can run past --time-limit; when they fail past
    it, the limit ended the translation (TranslationError "time_limit"), not the API."""
    import jaxvl.llm.translation as tr

    clock = itertools.count()  # a second passes at every reading: 2 s are gone by the end
    monkeypatch.setattr(tr.time, "monotonic", lambda: float(next(clock)))
    api = FakeAPI(httpx.ReadTimeout, repeat_last=True)
    with pytest.raises(TranslationError) as info:
        translate("deform the rope", None, client=api.client(max_retries=1),
                  cache_dir=tmp_path, time_limit_s=2.0)
    assert info.value.reason == "time_limit"
    assert "failed past the time limit of 2 s" in str(info.value)
    assert "timed out" in str(info.value)


def test_error_report_without_position():
    from jaxvl.llm import format_error_report

    report, line, column = format_error_report(ValueError("no stage"), "x = 1")
    assert (line, column) == (None, None) and report == "Error (ValueError):\nno stage"


def test_all_refusals_raise_translation_error(tmp_path):
    api = FakeAPI("refusal", repeat_last=True)
    with pytest.raises(TranslationError) as info:
        translate("deform the rope", None, client=api.client(), cache_dir=tmp_path, max_attempts=2)
    assert [a.error_kind for a in info.value.attempts] == ["refusal", "refusal"]


# --- transport faults ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "status,name", [(429, "error_429"), (500, "error_500"), (529, "error_529")]
)
def test_retryable_status_then_success(tmp_path, status, name):
    api = FakeAPI((status, name), "good_rope")
    t = translate("deform the rope", None, client=api.client(max_retries=2), cache_dir=tmp_path)
    assert len(api.requests) == 2 and t.n_attempts == 1 and t.attempts[0].ok
    assert api.requests[0] == api.requests[1]  # the SDK re-sent the same request


def test_rate_limit_exhausted_is_a_clear_error(tmp_path):
    api = FakeAPI((429, "error_429"), repeat_last=True)
    with pytest.raises(LLMTransportError, match="rate limited.*429.*after 2 retries") as info:
        translate("deform the rope", None, client=api.client(max_retries=2), cache_dir=tmp_path)
    assert len(api.requests) == 3 and isinstance(info.value.cause, anthropic.RateLimitError)


def test_server_error_exhausted_keeps_earlier_attempts(tmp_path):
    api = FakeAPI("bad_syntax_rope", (500, "error_500"), (500, "error_500"))
    with pytest.raises(LLMTransportError, match="server error \\(500\\) after 1 retries") as info:
        translate("deform the rope", None, client=api.client(max_retries=1), cache_dir=tmp_path)
    assert len(info.value.attempts) == 1 and info.value.attempts[0].error_kind == "syntax"


def test_timeout_retried_then_clear_error(tmp_path):
    api = FakeAPI(httpx.ReadTimeout, repeat_last=True)
    with pytest.raises(LLMTransportError, match="timed out") as info:
        translate("deform the rope", None, client=api.client(max_retries=2), cache_dir=tmp_path)
    assert len(api.requests) == 3  # first try + 2 retries
    assert isinstance(info.value.cause, anthropic.APITimeoutError)


def test_timeout_then_success(tmp_path):
    api = FakeAPI(httpx.ConnectTimeout, "good_rope")
    t = translate("deform the rope", None, client=api.client(max_retries=1), cache_dir=tmp_path)
    assert t.attempts[0].ok and len(api.requests) == 2


@pytest.mark.parametrize("config_dir", ["named", "default"])
def test_missing_api_key_is_explained(tmp_path, monkeypatch, config_dir):
    if config_dir == "default":  # no config dir named: the SDK looks under $HOME
        monkeypatch.delenv("ANTHROPIC_CONFIG_DIR")
        monkeypatch.setenv("HOME", str(tmp_path / "home"))
        monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "home" / ".config"))
    with pytest.raises(APIKeyError) as info:
        translate("deform the rope", None, cache_dir=tmp_path)
    msg = str(info.value)
    assert "ANTHROPIC_API_KEY" in msg and "export" in msg and "reference programs" in msg


def test_rejected_key_is_explained(tmp_path):
    api = FakeAPI((401, "error_401"))
    with pytest.raises(APIKeyError, match="rejected the key"):
        translate("deform the rope", None, client=api.client(max_retries=2), cache_dir=tmp_path)
    assert len(api.requests) == 1  # 401 is not retried


def test_model_is_configuration(tmp_path, monkeypatch):
    api = FakeAPI("good_rope", "good_rope")
    monkeypatch.setenv("JAXVL_MODEL", "claude-haiku-5-5")
    t = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    assert api.requests[0]["model"] == "claude-haiku-5-5" == t.model
    translate(
        "deform the rope", None, client=api.client(), cache_dir=tmp_path, model="claude-opus-5-5"
    )
    assert api.requests[1]["model"] == "claude-opus-5-5"  # the argument beats the variable


def test_core_imports_without_the_sdk():
    code = (
        "import sys; sys.modules['anthropic'] = None\n"
        "import jaxvl.llm, jaxvl.cli.compile, jaxvl.llm.evaluate\n"
        "from jaxvl.llm import make_client\n"
        "try:\n    make_client()\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert out.returncode == 0, out.stderr
    assert "'llm' extra" in out.stdout and "pip install" in out.stdout


# --- cache ---------------------------------------------------------------------------------


def test_cache_replays_offline_and_deterministically(tmp_path):
    api = FakeAPI("bad_syntax_rope", "bad_syntax_rope", "good_rope")
    first = translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    assert first.n_attempts == 3 and not any(a.cached for a in first.attempts)

    offline = FakeAPI()  # any request fails the test
    again = translate("deform the rope", None, client=offline.client(), cache_dir=tmp_path)
    assert offline.requests == [] and again.from_cache
    assert again.program == first.program
    assert [(a.answer, a.error) for a in again.attempts] == [
        (a.answer, a.error) for a in first.attempts
    ]
    # Replays need no key and no client at all.
    assert translate("deform the rope", None, cache_dir=tmp_path).program == first.program

    fresh = FakeAPI("good_rope")
    bypass = translate(
        "deform the rope", None, client=fresh.client(), cache_dir=tmp_path, use_cache=False
    )
    assert len(fresh.requests) == 1 and bypass.n_attempts == 1 and not bypass.from_cache


def test_unwritable_cache_warns_and_still_translates(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("a file where the cache directory should be")
    api = FakeAPI("good_rope")
    with pytest.warns(UserWarning, match="could not write the response cache"):
        t = translate("deform the rope", None, client=api.client(), cache_dir=blocker)
    assert t.attempts[0].ok


def test_cache_key_covers_the_request():
    base = {
        "model": "m",
        "prompt_version": "v",
        "prompt_sha256": "s",
        "scene_description": "d",
        "instruction": "i",
        "max_tokens": 10,
        "history": [],
    }
    k = request_key(base)
    assert len(k) == 64 and k == request_key(dict(reversed(list(base.items()))))
    for field, value in [
        ("model", "m2"),
        ("prompt_version", "v2"),
        ("scene_description", "e"),
        ("instruction", "j"),
        ("history", [["a", "err"]]),
    ]:
        assert request_key({**base, field: value}) != k, field


def test_cache_files_are_whole_and_corruption_is_a_miss(tmp_path):
    cache = ResponseCache(tmp_path)
    key = request_key({"a": 1})
    path = cache.put(key, {"a": 1}, {"text": "x"})
    assert cache.get(key) == {"text": "x"}
    assert [p.name for p in path.parent.iterdir()] == [f"{key}.json"]  # no temporary left
    path.write_text("{not json")
    with pytest.warns(UserWarning, match=r"cannot be read \(JSONDecodeError.*set aside as "
                                         rf"{key}.json.unreadable, asking again"):
        assert cache.get(key) is None
    assert (path.parent / f"{key}.json.unreadable").read_text() == "{not json"  # kept
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert cache.get(key) is None  # set aside: now a plain miss, with no warning
    # A well-formed file holding something that is not a reply is a miss for translate
    # too, and is set aside with a warning as well (it was skipped, then overwritten).
    api = FakeAPI("good_rope")
    translate("deform the rope", None, client=api.client(), cache_dir=tmp_path)
    (entry,) = [p for p in tmp_path.glob("*/*.json") if p != path]
    record = json.loads(entry.read_text())
    record["response"] = {"unexpected": True}
    entry.write_text(json.dumps(record))
    again = FakeAPI("good_rope")
    with pytest.warns(UserWarning, match=r"not a Messages-API reply .* set aside"):
        assert translate("deform the rope", None, client=again.client(),
                         cache_dir=tmp_path).program
    assert len(again.requests) == 1
    assert json.loads(entry.with_name(entry.name + ".unreadable").read_text()) == record


# --- normalisation ------------------------------------------------------------------------


def test_canonical_ignores_layout_variables_order_and_defaults():
    a = """
rope = get("rope")   # the rope
stage(
    sample("gripper", grasp(frontend(rope)), vertical()),
    optimize(
        require(similar(rope, goal('rope')), end=1),
        keep(touch(frontend(rope)), start=0),
        keep(roll() < 0.1),
    )
)
"""
    b = (
        "stage(sample('gripper', vertical(), grasp(frontend(\"Rope\"))), optimize("
        "keep(lt(roll(), 0.10)), keep(touch(frontend(get('rope')))), "
        "require(similar('rope', goal(\"rope\")))))"
    )
    assert canonical(a) == canonical(b) and same_program(a, b)
    assert tokens(a) != tokens(b)
    assert not same_program(a, b.replace("frontend", "backend"))
    assert not same_program(a, b.replace("0.10", "0.2"))
    assert canonical('sample("rolling_pin")') == canonical("sample('rolling pin')")
    with pytest.raises(NormalizeError, match="line 1"):
        canonical("stage(")


def test_tokens_ignore_comments_quotes_and_trailing_commas():
    assert tokens("keep(touch('a'),)  # c\n\n") == tokens('keep(touch("a"))')


# --- a scene: the checker's errors -----------------------------------------------------------


def rope_scene():
    from jaxvl.scene import Scene, SceneObject

    x = np.stack([np.linspace(0.3, 0.7, 40), np.full(40, 0.03), np.full(40, 0.5)], axis=1)
    return Scene(
        [
            SceneObject(
                name="rope", color="white", shape="rope", material="rubber", x=x.astype(np.float32)
            )
        ]
    )


def test_checker_errors_are_repaired_twice(tmp_path):
    scene = rope_scene()
    api = FakeAPI("bad_object_rope", "bad_function_rope", "good_rope")
    t = translate(
        "grasp the front of the rope and deform it",
        scene,
        goal_scene=scene,
        client=api.client(),
        cache_dir=tmp_path,
    )
    assert t.n_attempts == 3 and t.checked is not None
    assert "'rope'" in api.requests[0]["messages"][0]["content"]  # the scene description
    obj_err, fn_err = t.attempts[0], t.attempts[1]
    assert obj_err.error_kind == "unknown_object" and "blue rope" in obj_err.error
    assert fn_err.error_kind == "unknown_function" and "require" in fn_err.error
    second, third = api.user_turns(1)[-1], api.user_turns(2)[-1]
    assert obj_err.error.splitlines()[0] in second and "rope" in second
    assert "requre" in third and "require" in third
    assert len(api.requests[2]["messages"]) == 5


def test_a_cache_file_under_another_request_s_name_is_not_its_answer(tmp_path):
    """A record copied or moved to another key's file name used to answer that request."""
    cache = ResponseCache(tmp_path)
    k1, k2 = request_key({"a": 1}), request_key({"a": 2})
    p1 = cache.put(k1, {"a": 1}, {"text": "one"})
    cache.path(k2).parent.mkdir(parents=True, exist_ok=True)
    cache.path(k2).write_bytes(p1.read_bytes())  # request 1's record as request 2's file
    with pytest.warns(UserWarning, match="record of another request"):
        assert cache.get(k2) is None
    assert cache.get(k1) == {"text": "one"}  # its own name still answers
    # The key field alone, or the key data alone, disagreeing is caught too.
    record = json.loads(p1.read_text())
    for edit in ({"key": k2}, {"key_data": {"a": 2}}):
        p1.write_text(json.dumps({**record, **edit}))
        with pytest.warns(UserWarning, match="record of another request"):
            assert cache.get(k1) is None
        p1.with_name(p1.name + ".unreadable").unlink()
