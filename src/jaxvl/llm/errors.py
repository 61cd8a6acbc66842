"""Errors of the language-model layer.

`LLMError` is the base. `APIKeyError` means no usable credentials (missing or rejected);
`LLMTransportError` means the API could not be reached or kept failing after the SDK's
retries (timeouts, rate limits, server errors); `TranslationError` means every attempt
produced a program that does not parse or check (or the time limit ran out). The last two
carry the attempts made so far, so nothing the model said is lost.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from jaxvl.llm.translation import Attempt

MISSING_KEY_HELP = (
    "no Anthropic API key found: set the ANTHROPIC_API_KEY environment variable "
    "(export ANTHROPIC_API_KEY=sk-ant-...; keys are made at https://console.anthropic.com), "
    "or, from Python, pass a configured anthropic.Anthropic client (translate(..., "
    "client=...)). Translation is only needed for new "
    "instructions: the dataset's tasks carry reference programs (stages[].program in "
    "task.json) that solve without any key, and answers already in the response cache "
    "replay offline."
)

CACHED_HINT = (
    "{n} of the {of} answers came from the response cache, so asking again replays them; "
    "`jaxvl compile --no-cache` (translate(..., use_cache=False)) asks the model anew"
)

MISSING_SDK_HELP = (
    "the Anthropic SDK is not installed; install the 'llm' extra: pip install 'jaxvl[llm]' "
    "(or pip install 'anthropic>=2.20,<3')"
)


class LLMError(RuntimeError):
    """Base class of the errors raised by `jaxvl.llm`."""


class APIKeyError(LLMError):
    """No API key is configured, or the API rejected it."""


class LLMTransportError(LLMError):
    """The API could not be reached, or kept failing after the retries.

    Attributes:
        attempts: the attempts completed before the failure.
        cause: the SDK's exception.
    """

    def __init__(self, message: str, attempts: list[Attempt] | None = None, cause=None):
        super().__init__(message)
        self.attempts = list(attempts or [])
        self.cause = cause


class TranslationError(LLMError):
    """No attempt gave a program that parses and checks.

    Attributes:
        instruction: the instruction that was translated.
        attempts: every attempt, in order, with its raw answer, program and error.
        reason: why it stopped ("max_attempts" or "time_limit").
    """

    def __init__(self, instruction: str, attempts: list[Attempt], reason: str,
                 note: str | None = None):
        self.instruction = instruction
        self.attempts = list(attempts)
        self.reason = reason
        self.note = note  # what ended it, when not an attempt (a request past the limit)
        super().__init__(self._message())

    def _message(self) -> str:
        why = {
            "max_attempts": f"after {len(self.attempts)} attempt(s)",
            "time_limit": f"within the time limit ({len(self.attempts)} attempt(s))",
        }.get(self.reason, self.reason)
        lines = [f"no valid program for {self.instruction!r} {why}:"]
        for a in self.attempts:
            error = (a.error or "ok").replace("\n", "\n      ")
            lines.append(f"  attempt {a.index}: {error}")
        if self.note:
            lines.append(f"  then: {self.note}")
        cached = sum(bool(getattr(a, "cached", False)) for a in self.attempts)
        if cached:  # the same conversation replays the same answers: say how to ask anew
            lines.append(f"  ({CACHED_HINT.format(n=cached, of=len(self.attempts))})")
        return "\n".join(lines)
