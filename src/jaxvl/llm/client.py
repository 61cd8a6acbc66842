"""The one place that talks to the Anthropic SDK.

The SDK is an optional dependency (the `llm` extra): it is imported inside these
functions, never at module import, so `import jaxvl.llm` works without it.

Retries are the SDK's: `anthropic.Anthropic(max_retries=..., timeout=...)` retries
connection errors, timeouts, 408, 409, 429 and 5xx answers with exponential backoff
(0.5 s doubling to 8 s, with jitter, or what a `retry-after` header asks). When the
retries are spent the SDK raises, and `send` turns the exception into an `LLMError` that
says what failed and what to do. A request that got an answer returns a `Reply`, also
when the model refused or said nothing: those are failed attempts for the caller's
repair loop, not transport errors.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from typing import Any

from jaxvl.llm.errors import MISSING_KEY_HELP, MISSING_SDK_HELP, APIKeyError, LLMTransportError

DEFAULT_MODEL = "claude-sonnet-5-5"
MODEL_ENV = "JAXVL_MODEL"
DEFAULT_MAX_TOKENS = 2048
DEFAULT_MAX_RETRIES = 3
DEFAULT_REQUEST_TIMEOUT_S = 60.0


def resolve_model(model: str | None = None) -> str:
    """The model name: the argument, else `$JAXVL_MODEL`, else `DEFAULT_MODEL`."""
    if model:
        return model
    return os.environ.get(MODEL_ENV) or DEFAULT_MODEL


def import_anthropic():
    """The `anthropic` module, or an `ImportError` naming the `llm` extra."""
    try:
        import anthropic
    except ImportError as e:
        raise ImportError(MISSING_SDK_HELP) from e
    return anthropic


def make_client(
    *, max_retries: int = DEFAULT_MAX_RETRIES, timeout_s: float = DEFAULT_REQUEST_TIMEOUT_S
):
    """An `anthropic.Anthropic` client with the given retry settings.

    Args:
        max_retries: retries after the first try, for connection errors, timeouts, 429 and
            5xx answers (the SDK's backoff between them).
        timeout_s: the per-request timeout in seconds.

    Raises:
        ImportError: the SDK is not installed (names the `llm` extra).
        APIKeyError: no credentials are configured (says how to set ANTHROPIC_API_KEY).
    """
    anthropic = import_anthropic()
    try:
        client = anthropic.Anthropic(max_retries=max_retries, timeout=timeout_s)
    except anthropic.CredentialsError as e:  # a profile/config dir is named but unusable
        raise APIKeyError(f"{MISSING_KEY_HELP} (the SDK says: {e})") from e
    has_credentials = (
        getattr(client, "api_key", None)
        or getattr(client, "auth_token", None)
        or getattr(client, "credentials", None) is not None
    )
    if not has_credentials:
        client.close()
        raise APIKeyError(MISSING_KEY_HELP)
    return client


@dataclass(frozen=True)
class Reply:
    """What one request returned.

    Attributes:
        text: the concatenated text blocks of the answer ("" when there were none).
        stop_reason: the API's stop reason ("end_turn", "max_tokens", "refusal", ...).
        model: the model that answered.
        message_id: the API's message id.
        input_tokens, output_tokens: usage reported by the API.
    """

    text: str
    stop_reason: str | None
    model: str
    message_id: str
    input_tokens: int
    output_tokens: int

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Reply:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__})


def send(
    client,
    *,
    model: str,
    system: str,
    messages: list[dict[str, str]],
    max_tokens: int = DEFAULT_MAX_TOKENS,
    timeout_s: float | None = None,
) -> Reply:
    """One Messages-API request (the SDK retries inside it).

    Args:
        client: an `anthropic.Anthropic` client.
        model: the model name.
        system: the system prompt.
        messages: alternating user/assistant turns, ending with a user turn.
        max_tokens: the answer's token limit.
        timeout_s: this request's timeout (None: the client's).

    Returns:
        The `Reply`.

    Raises:
        APIKeyError: credentials missing or rejected (401/403).
        LLMTransportError: timeout, connection failure, rate limit or server error after
            the retries; or a request the API rejected (400, 404: often an unknown model).
    """
    anthropic = import_anthropic()
    kwargs: dict[str, Any] = {}
    if timeout_s is not None:
        kwargs["timeout"] = timeout_s
    try:
        message = client.messages.create(
            model=model,
            max_tokens=max_tokens,
            # The system prompt (DSL reference and examples) is the same for every request:
            # marked for prompt caching, repairs and further instructions read it at a
            # fraction of the input price.
            system=[{"type": "text", "text": system, "cache_control": {"type": "ephemeral"}}],
            messages=messages,
            **kwargs,
        )
    except anthropic.APITimeoutError as e:
        raise LLMTransportError(
            f"the request to the Anthropic API timed out (after {client.max_retries} "
            "retries); try again later or raise the timeout",
            cause=e,
        ) from e
    except anthropic.APIConnectionError as e:
        raise LLMTransportError(
            f"could not connect to the Anthropic API at {client.base_url} (after "
            f"{client.max_retries} retries): {e}; check the network or ANTHROPIC_BASE_URL",
            cause=e,
        ) from e
    except anthropic.CredentialsError as e:
        raise APIKeyError(f"{MISSING_KEY_HELP} (the SDK says: {e})") from e
    except anthropic.AuthenticationError as e:
        raise APIKeyError(
            f"the Anthropic API rejected the key (401): {e.message}. The key was found "
            "but is not valid: check that ANTHROPIC_API_KEY (or the client's api_key) is "
            "a current key of your account (https://console.anthropic.com)"
        ) from e
    except anthropic.PermissionDeniedError as e:
        raise APIKeyError(f"the API key may not use model {model!r} (403): {e.message}") from e
    except anthropic.RateLimitError as e:
        raise LLMTransportError(
            f"rate limited by the Anthropic API (429) after {client.max_retries} retries: "
            f"{e.message}; wait a minute and try again (answers already received are "
            "cached; from Python, translate(..., max_retries=N) waits longer)",
            cause=e,
        ) from e
    except anthropic.NotFoundError as e:
        raise LLMTransportError(
            f"the API answered 404 for model {model!r}: {e.message}; set the model with "
            f"--model or ${MODEL_ENV}",
            cause=e,
        ) from e
    except anthropic.APIStatusError as e:
        kind = "server error" if e.status_code >= 500 else "request rejected"
        retried = f" after {client.max_retries} retries" if e.status_code >= 500 else ""
        raise LLMTransportError(
            f"Anthropic API {kind} ({e.status_code}){retried}: {e.message}", cause=e
        ) from e
    except TypeError as e:
        # The SDK raises TypeError at request time when no credential was resolved at all.
        if "authentication" in str(e).lower():
            raise APIKeyError(MISSING_KEY_HELP) from e
        raise
    text = "".join(
        getattr(block, "text", "") for block in (message.content or []) if block.type == "text"
    )
    usage = message.usage
    return Reply(
        text=text,
        stop_reason=message.stop_reason,
        model=message.model,
        message_id=message.id,
        input_tokens=int(getattr(usage, "input_tokens", 0) or 0),
        output_tokens=int(getattr(usage, "output_tokens", 0) or 0),
    )
