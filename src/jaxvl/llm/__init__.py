"""Natural language -> checked DSL programs with the Anthropic API.

`translate(instruction, scene)` asks the model for a program, validates it with the DSL's
parser and checker, and feeds errors back for repair; answers are cached on disk, so a
repeated run is offline and deterministic. The `anthropic` SDK (the `llm` extra) is
imported only when a request is actually sent: this package imports without it.
"""

from jaxvl.llm.cache import ResponseCache, default_cache_dir, request_key
from jaxvl.llm.client import DEFAULT_MODEL, MODEL_ENV, Reply, make_client, resolve_model, send
from jaxvl.llm.errors import APIKeyError, LLMError, LLMTransportError, TranslationError
from jaxvl.llm.extract import extract_program
from jaxvl.llm.prompt import PROMPT_VERSION, PromptFileError, PromptTemplate, load_prompt
from jaxvl.llm.translation import (
    Attempt,
    Translation,
    build_messages,
    describe_scene,
    dsl_validate,
    format_error_report,
    translate,
)

__all__ = [
    "DEFAULT_MODEL",
    "MODEL_ENV",
    "PROMPT_VERSION",
    "APIKeyError",
    "Attempt",
    "LLMError",
    "LLMTransportError",
    "PromptFileError",
    "PromptTemplate",
    "Reply",
    "ResponseCache",
    "Translation",
    "TranslationError",
    "build_messages",
    "default_cache_dir",
    "describe_scene",
    "dsl_validate",
    "extract_program",
    "format_error_report",
    "load_prompt",
    "make_client",
    "request_key",
    "resolve_model",
    "send",
    "translate",
]
