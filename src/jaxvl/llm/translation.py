"""Natural language -> a DSL program that parses and checks, with repair by feedback.

`translate` sends the prompt (DSL reference, examples, the scene description and the
instruction) to the model, extracts the program from the answer and validates it (by
default `jaxvl.dsl.parse` then `jaxvl.dsl.check` against the scene). When validation
fails, the next request continues the conversation: the model's answer, then a user turn
with the failed program and the error (kind, line, column, the offending line with a
caret, and the checker's message, which names expected tokens or the nearest valid
names), asking for a fix. Refusals and empty answers are failed attempts too; they are
not added to the conversation (an assistant turn must have content), so the next attempt
re-asks the same question. The loop stops at the first valid program, after
`max_attempts`, or when `time_limit_s` has passed (measured before each request; each
request's timeout is capped by the time left).

Every request goes through the response cache first (see `jaxvl.llm.cache`): the key
holds the model, prompt version and hash, scene description, instruction, sampling
settings and all earlier attempts, so a second run replays the same answers offline and
takes the same path. The validator is deterministic, so it is re-run on cached answers
rather than stored. Programs are data: nothing from the model is executed.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from jaxvl.llm.cache import ResponseCache, request_key
from jaxvl.llm.client import (
    DEFAULT_MAX_RETRIES,
    DEFAULT_MAX_TOKENS,
    DEFAULT_REQUEST_TIMEOUT_S,
    Reply,
    make_client,
    resolve_model,
    send,
)
from jaxvl.llm.errors import LLMTransportError, TranslationError
from jaxvl.llm.extract import extract_program, program_blocks
from jaxvl.llm.prompt import PROMPT_VERSION, PromptTemplate, load_prompt

NO_SCENE_DESCRIPTION = (
    "(no scene was given: refer to the objects only with the words of the instruction)"
)

Validator = Callable[[str, Any, Any], Any]


@dataclass
class Attempt:
    """One request and what came of it.

    Attributes:
        index: 1-based attempt number.
        answer: the model's raw answer text.
        program: the program extracted from the answer (None when none was found).
        error: why the attempt failed (None when the program is valid).
        error_kind: "refusal", "empty", "no_program", "several_programs" (two fenced
            blocks call stage(...)), "truncated" (stop_reason max_tokens), or the DSL error's kind
            ("syntax", "name", "type", ...).
        line, column: where the DSL error is (1-based), when it says.
        feedback: the follow-up message sent to the model after this attempt.
        stop_reason: the API's stop reason.
        cached: the answer came from the cache (no network call).
        seconds: wall time of the request (0 for cached answers).
    """

    index: int
    answer: str
    program: str | None
    error: str | None
    error_kind: str | None = None
    line: int | None = None
    column: int | None = None
    feedback: str | None = None
    stop_reason: str | None = None
    cached: bool = False
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Translation:
    """A program that parses and checks against the scene, and how it was reached.

    Attributes:
        program: the program text.
        attempts: every attempt in order; the last one is the valid one.
        instruction: the instruction translated.
        model: the model name.
        prompt_version: the prompt file's version.
        scene_description: the scene text given to the model.
        checked: what the validator returned for the program (a `CheckedProgram` with the
            default validator and a scene).
    """

    program: str
    attempts: list[Attempt]
    instruction: str
    model: str
    prompt_version: str
    scene_description: str
    checked: Any = field(default=None, repr=False, compare=False)

    @property
    def n_attempts(self) -> int:
        return len(self.attempts)

    @property
    def from_cache(self) -> bool:
        """True when no attempt needed the network."""
        return all(a.cached for a in self.attempts)

    def to_json(self) -> dict[str, Any]:
        return {
            "program": self.program,
            "instruction": self.instruction,
            "model": self.model,
            "prompt_version": self.prompt_version,
            "scene_description": self.scene_description,
            "attempts": [a.to_json() for a in self.attempts],
        }


def dsl_validate(program: str, scene=None, goal_scene=None):
    """The default validator: `jaxvl.dsl.parse`, then `jaxvl.dsl.check` when a scene is given.

    Returns:
        The `CheckedProgram` (or the parsed `Program` when `scene` is None).

    Raises:
        jaxvl.dsl.DSLError: the program does not parse or check.
    """
    from jaxvl import dsl

    parsed = dsl.parse(program)
    if scene is None:
        return parsed
    return dsl.check(parsed, scene, goal_scene)


def invalid_program_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean "the program is wrong" (fed back), not "the code is broken"."""
    errors: list[type[BaseException]] = [ValueError]
    try:
        from jaxvl.dsl import DSLError
    except ImportError:
        return tuple(errors)
    errors.append(DSLError)
    return tuple(errors)


def describe_scene(scene) -> str:
    """The scene's prompt text (`jaxvl.scene.describe`), or a note when there is no scene."""
    if scene is None:
        return NO_SCENE_DESCRIPTION
    if isinstance(scene, str):
        return scene
    from jaxvl.scene import describe

    return describe(scene)


def format_error_report(err: BaseException, program: str) -> tuple[str, int | None, int | None]:
    """The error as shown to the model: kind and position, the offending line, the message.

    Args:
        err: the validator's exception; `.kind`, `.line`, `.column` are used when present.
        program: the program that failed.

    Returns:
        (report text, line, column).
    """
    if callable(getattr(err, "with_source", None)) and not getattr(err, "source_line", ""):
        err = err.with_source(program)  # a DSLError raised without the text: add its line
    kind = getattr(err, "kind", None) or type(err).__name__
    line = getattr(err, "line", None)
    column = getattr(err, "column", None)
    line = int(line) if isinstance(line, int) and line > 0 else None
    column = int(column) if isinstance(column, int) and column > 0 else None
    where = ""
    if line is not None:
        where = f" at line {line}" + (f", column {column}" if column is not None else "")
    text = str(err)
    parts = [f"Error ({kind}){where}:", text]
    lines = program.splitlines()
    shown = line is not None and line <= len(lines) and lines[line - 1].strip() in text
    if line is not None and line <= len(lines) and not shown:
        gutter = f"{line:>4} | "
        parts.append("")
        parts.append(gutter + lines[line - 1])
        if column is not None:
            from jaxvl.dsl.errors import caret_under

            parts.append(" " * len(gutter) + caret_under(lines[line - 1], column))
    return "\n".join(parts), line, column


def _judge(
    index: int,
    reply: Reply,
    cached: bool,
    seconds: float,
    template: PromptTemplate,
    validate: Validator,
    scene,
    goal_scene,
) -> tuple[Attempt, Any]:
    """Extract and validate the program of one reply; returns the attempt and the check."""
    base = {
        "index": index,
        "answer": reply.text,
        "stop_reason": reply.stop_reason,
        "cached": cached,
        "seconds": seconds,
    }
    if reply.stop_reason == "refusal":
        error = "the model declined to answer (stop_reason 'refusal')"
        return Attempt(program=None, error=error, error_kind="refusal", **base), None
    if not reply.text.strip():
        error = f"the answer was empty (stop_reason {reply.stop_reason!r})"
        return Attempt(program=None, error=error, error_kind="empty", **base), None
    program = extract_program(reply.text)
    if program is None:
        problem = "It has no fenced code block and no line that starts a statement."
        if reply.stop_reason == "max_tokens":
            problem += " The answer was cut off at the token limit; answer with the program only."
        error = f"no program found in the answer. {problem}"
        feedback = template.no_program_message(problem)
        attempt = Attempt(
            program=None, error=error, error_kind="no_program", feedback=feedback, **base
        )
        return attempt, None
    several = len(program_blocks(reply.text))
    if several > 1:
        problem = (f"It has {several} code blocks that call stage(...), and I cannot tell "
                   "whether they are drafts of one program or parts of it.")
        error = f"several programs in the answer. {problem}"
        feedback = template.no_program_message(problem)
        return Attempt(program=program, error=error, error_kind="several_programs",
                       feedback=feedback, **base), None
    try:
        checked = validate(program, scene, goal_scene)
    except invalid_program_errors() as err:
        report, line, column = format_error_report(err, program)
        if reply.stop_reason == "max_tokens":
            report += "\n(Your answer was cut off at the token limit: keep the program short.)"
        attempt = Attempt(
            program=program,
            error=str(err),
            error_kind=getattr(err, "kind", None) or type(err).__name__,
            line=line,
            column=column,
            feedback=template.repair_message(program, report),
            **base,
        )
        return attempt, None
    if reply.stop_reason == "max_tokens":
        # It parses and checks, but the answer was cut off: a program that ends early can
        # still be valid (a stage short, a term short), so it is not taken.
        problem = ("The answer was cut off at the token limit, so the program may be "
                   "missing its end; answer with the program only, without explanation.")
        error = ("the answer was cut off at the token limit (stop_reason 'max_tokens'); "
                 "its program checks but may be incomplete")
        return Attempt(program=program, error=error, error_kind="truncated",
                       feedback=template.no_program_message(problem), **base), None
    return Attempt(program=program, error=None, **base), checked


def build_messages(
    template: PromptTemplate, description: str, instruction: str, attempts: list[Attempt]
) -> list[dict[str, str]]:
    """The conversation for the next request: the question, then each repairable attempt.

    An attempt with an answer adds the answer (assistant turn) and its feedback (user turn);
    a refusal or an empty answer adds nothing, so the question is asked again.
    """
    messages = [{"role": "user", "content": template.user_message(description, instruction)}]
    for a in attempts:
        if a.feedback is None:
            continue
        messages.append({"role": "assistant", "content": a.answer.strip()})
        messages.append({"role": "user", "content": a.feedback})
    return messages


def _cached_reply(cache: ResponseCache, key: str) -> Reply | None:
    """The cached reply for `key`; None when absent or not a reply (then set aside with
    a warning, and asked again)."""
    stored = cache.get(key)
    if stored is None:
        return None
    try:
        reply = Reply.from_json(stored)
    except (KeyError, TypeError) as e:
        cache.discard(key, f"not a Messages-API reply ({type(e).__name__}: {e})")
        return None
    if not isinstance(reply.text, str):
        cache.discard(key, "its reply has no text")
        return None
    return reply


def translate(
    instruction: str,
    scene=None,
    *,
    goal_scene=None,
    model: str | None = None,
    max_attempts: int = 4,
    time_limit_s: float = 120.0,
    cache_dir=None,
    use_cache: bool = True,
    client=None,
    validate: Validator | None = None,
    description: str | None = None,
    max_tokens: int = DEFAULT_MAX_TOKENS,
    max_retries: int = DEFAULT_MAX_RETRIES,
    request_timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S,
    prompt_version: str = PROMPT_VERSION,
) -> Translation:
    """Translate an instruction into a program that parses and checks against `scene`.

    Args:
        instruction: the natural-language instruction (one stage or a whole task).
        scene: the `jaxvl.scene.Scene` the program runs on (its description goes into the
            prompt and the checker resolves names against it); None: syntax check only.
        goal_scene: the next key frame, for `goal(...)` names (passed to the checker).
        model: the model name; default `$JAXVL_MODEL`, else `DEFAULT_MODEL`.
        max_attempts: the most requests (first try plus repairs), >= 1.
        time_limit_s: the total time budget in seconds, > 0: checked before each request,
            and a request's timeout is at most the time left. The SDK's retries of one
            request (and a `retry-after` wait) can run past it; a request that fails past
            it ends in a `TranslationError` with reason "time_limit".
        cache_dir: the response cache's directory (default `default_cache_dir()`).
        use_cache: False: ask the API even when an answer is cached (fresh answers are still
            stored, replacing the old ones).
        client: an `anthropic.Anthropic` client to use (default: one made with
            `max_retries` and `request_timeout_s`, only when a request is not cached).
        validate: `validate(program, scene, goal_scene)` raising on an invalid program;
            default `dsl_validate`. Raised `ValueError`s and `DSLError`s are fed back.
        description: the scene text for the prompt (default `jaxvl.scene.describe(scene)`).
        max_tokens: the answer's token limit.
        max_retries: the SDK's retries per request (own client only).
        request_timeout_s: the timeout of one request in seconds.
        prompt_version: which prompt file to use.

    Returns:
        The `Translation`.

    Raises:
        TranslationError: no valid program within `max_attempts` or `time_limit_s`; holds
            every attempt.
        APIKeyError: a request was needed and no API key is configured.
        LLMTransportError: the API kept failing (after the SDK's retries); holds the
            attempts made before.
        ImportError: a request was needed and the SDK is missing (names the `llm` extra).
    """
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError(f"instruction must be a non-empty string, got {instruction!r}")
    if not isinstance(max_attempts, int) or max_attempts < 1:
        raise ValueError(f"max_attempts must be an integer >= 1, got {max_attempts!r}")
    if not time_limit_s > 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s!r}")
    instruction = instruction.strip()
    model = resolve_model(model)
    template = load_prompt(prompt_version)
    validate = validate or dsl_validate
    if description is None:
        description = describe_scene(scene)
    cache = ResponseCache(cache_dir)
    owns_client = False
    attempts: list[Attempt] = []
    start = time.monotonic()
    try:
        for index in range(1, max_attempts + 1):
            remaining = time_limit_s - (time.monotonic() - start)
            if remaining <= 0:
                raise TranslationError(instruction, attempts, "time_limit")
            messages = build_messages(template, description, instruction, attempts)
            key_data = {
                "model": model,
                "prompt_version": template.version,
                "prompt_sha256": template.sha256,
                "scene_description": description,
                "instruction": instruction,
                "max_tokens": max_tokens,
                "history": [[a.answer, a.error] for a in attempts],
            }
            key = request_key(key_data)
            reply = _cached_reply(cache, key) if use_cache else None
            cached = reply is not None
            t0 = time.monotonic()
            if reply is None:
                if client is None:
                    client = make_client(max_retries=max_retries, timeout_s=request_timeout_s)
                    owns_client = True
                try:
                    reply = send(
                        client,
                        model=model,
                        system=template.system,
                        messages=messages,
                        max_tokens=max_tokens,
                        timeout_s=min(request_timeout_s, remaining),
                    )
                except LLMTransportError as e:
                    e.attempts = list(attempts)
                    if time.monotonic() - start >= time_limit_s:
                        # the request ran out the time limit (its own retries included):
                        # the limit ended the translation, not the API
                        raise TranslationError(instruction, attempts, "time_limit",
                                               note=f"the request failed past the time "
                                                    f"limit of {time_limit_s:g} s: {e}") from e
                    raise
                try:
                    cache.put(key, key_data, reply.to_json())
                except OSError as e:  # a read-only cache must not lose a paid-for answer
                    warnings.warn(
                        f"could not write the response cache at {cache.root}: {e}", stacklevel=2
                    )
            seconds = 0.0 if cached else time.monotonic() - t0
            attempt, checked = _judge(
                index, reply, cached, seconds, template, validate, scene, goal_scene
            )
            attempts.append(attempt)
            if attempt.ok:
                return Translation(
                    program=attempt.program,
                    attempts=attempts,
                    instruction=instruction,
                    model=model,
                    prompt_version=template.version,
                    scene_description=description,
                    checked=checked,
                )
        raise TranslationError(instruction, attempts, "max_attempts")
    finally:
        if owns_client:
            client.close()
