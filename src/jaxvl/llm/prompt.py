"""The translation prompt: a versioned text file shipped inside the package.

The prompt follows the paper's GPT-4 prompt (DiffVL appendix): the DSL's functions with
their meanings, examples of composing them, pairs of instruction and program, then the
scene description and the instruction to translate. It lives in
`jaxvl/llm/prompts/translate_<version>.md` as one file with named sections:

    prompt-version: translate-v1
    === system ===       the DSL reference, composition examples, few-shot pairs, rules
    === user ===         the request: $scene, $instruction
    === repair ===       the follow-up after a failed program: $program, $error
    === no_program ===   the follow-up when no program could be taken from the answer: $problem

Placeholders use `string.Template` syntax (`$name`): the DSL has no `$`, so the program
text and the examples need no escaping. Changing the file's text changes `prompt_sha256()`
and so every cache key; a change of meaning should also bump `PROMPT_VERSION` (and the
file name) so that recorded results say which prompt produced them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.resources
import string
from dataclasses import dataclass

PROMPT_VERSION = "translate-v1"
_SECTIONS = ("system", "user", "repair", "no_program")
_PLACEHOLDERS = {
    "system": set(),
    "user": {"scene", "instruction"},
    "repair": {"program", "error"},
    "no_program": {"problem"},
}


class PromptFileError(ValueError):
    """The prompt file shipped with the package is malformed (names the file and section)."""


@dataclass(frozen=True)
class PromptTemplate:
    """The sections of one prompt file.

    Attributes:
        version: the `prompt-version:` header of the file.
        system: the system prompt (DSL reference, examples, rules).
        user: the first user turn, with `$scene` and `$instruction`.
        repair: the follow-up after a failed program, with `$program` and `$error`.
        no_program: the follow-up when no program could be taken from the answer (none,
            several, or cut off), with `$problem`.
        sha256: hex digest of the whole file's text.
    """

    version: str
    system: str
    user: str
    repair: str
    no_program: str
    sha256: str

    def user_message(self, scene: str, instruction: str) -> str:
        """The first request: the scene description and the instruction."""
        return string.Template(self.user).substitute(scene=scene, instruction=instruction)

    def repair_message(self, program: str, error: str) -> str:
        """The follow-up carrying the failed program and the error report."""
        return string.Template(self.repair).substitute(program=program, error=error)

    def no_program_message(self, problem: str) -> str:
        """The follow-up when no program could be extracted from the answer."""
        return string.Template(self.no_program).substitute(problem=problem)


def parse_prompt_file(text: str, source: str = "<prompt>") -> PromptTemplate:
    """Split a prompt file into its sections and check them.

    Args:
        text: the whole file.
        source: the file name used in error messages.

    Returns:
        The `PromptTemplate`.

    Raises:
        PromptFileError: a missing header or section, an unknown section, or a section
            whose placeholders differ from the expected ones.
    """
    lines = text.splitlines()
    if not lines or not lines[0].startswith("prompt-version:"):
        raise PromptFileError(f"{source}: line 1 must be 'prompt-version: <version>'")
    version = lines[0].split(":", 1)[1].strip()
    sections: dict[str, list[str]] = {}
    current = None
    for lineno, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if stripped.startswith("=== ") and stripped.endswith(" ==="):
            current = stripped[4:-4].strip()
            if current not in _SECTIONS:
                raise PromptFileError(
                    f"{source}:{lineno}: unknown section {current!r}; expected {list(_SECTIONS)}"
                )
            if current in sections:
                raise PromptFileError(f"{source}:{lineno}: section {current!r} appears twice")
            sections[current] = []
        elif current is None:
            if stripped:
                raise PromptFileError(f"{source}:{lineno}: text before the first section")
        else:
            sections[current].append(line)
    missing = [s for s in _SECTIONS if s not in sections]
    if missing:
        raise PromptFileError(f"{source}: missing section(s) {missing}")
    bodies = {name: "\n".join(body).strip() for name, body in sections.items()}
    for name, body in bodies.items():
        found = {
            m.group("named") or m.group("braced")
            for m in string.Template.pattern.finditer(body)
            if m.group("named") or m.group("braced")
        }
        if found != _PLACEHOLDERS[name]:
            raise PromptFileError(
                f"{source}: section {name!r} has placeholders {sorted(found)}; "
                f"expected {sorted(_PLACEHOLDERS[name])}"
            )
    return PromptTemplate(
        version=version,
        sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        **bodies,
    )


@functools.lru_cache(maxsize=4)
def load_prompt(version: str = PROMPT_VERSION) -> PromptTemplate:
    """Load the prompt file of `version` shipped in `jaxvl/llm/prompts/`.

    Raises:
        PromptFileError: no file for that version, or its header names another version.
    """
    name = f"{version.replace('-', '_')}.md"
    resource = importlib.resources.files("jaxvl.llm").joinpath("prompts", name)
    if not resource.is_file():
        raise PromptFileError(f"no prompt file {name!r} for prompt version {version!r}")
    template = parse_prompt_file(resource.read_text(encoding="utf-8"), source=name)
    if template.version != version:
        raise PromptFileError(
            f"{name}: header says version {template.version!r}, expected {version!r}"
        )
    return template
