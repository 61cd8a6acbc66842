"""Find the program inside a model's answer.

The prompt asks for one ```dsl fenced block, but answers vary: another language tag or
none, prose before and after, several blocks (a draft and a fix, or snippets in an
explanation), a block cut off by the token limit, or no fence at all. The rules, in order:

1. Fenced blocks (``` or ~~~, any tag). A block whose fence is never closed runs to the
   end of the answer (a truncated answer). Among the blocks, those that contain a
   `stage(` call are preferred, and among those the ones tagged `dsl`; of the remaining
   candidates the last one wins (answers put the final version last). The translator
   does not guess between two blocks that both call `stage(`: a draft and its fix, or a
   program split into one block per stage, read alike, and taking either one silently
   could drop a stage. `program_blocks` counts them, and the translator asks again.
2. No fence: the program starts at the first line that looks like a statement
   (`name = ...` or `stage(`), and ends at the last line that closes a parenthesis.
   A leading `Program:` label, as in the paper's few-shot format, is dropped.

Nothing here judges whether the program is valid; the DSL's parser does that.
"""

from __future__ import annotations

import re

_FENCE = re.compile(r"^[ \t]*(?P<fence>`{3,}|~{3,})[ \t]*(?P<tag>[^\s`]*)[^\n]*$", re.MULTILINE)
_STATEMENT_START = re.compile(r"^\s*(?:[A-Za-z_]\w*\s*=(?!=)|stage\s*\()")
_PROGRAM_LABEL = re.compile(r"^\s*program\s*:\s*", re.IGNORECASE)


def _fenced_blocks(text: str) -> list[tuple[str, str]]:
    """(tag, body) of each fenced block, in order."""
    blocks = []
    pos = 0
    while True:
        opening = _FENCE.search(text, pos)
        if opening is None:
            return blocks
        fence = opening.group("fence")
        body_start = opening.end() + 1
        closing = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$", re.MULTILINE)
        end = closing.search(text, body_start)
        if end is None:
            blocks.append((opening.group("tag").lower(), text[body_start:]))
            return blocks
        blocks.append((opening.group("tag").lower(), text[body_start : end.start()]))
        pos = end.end()


def _unfenced_program(text: str) -> str | None:
    lines = text.splitlines()
    start = None
    for i, line in enumerate(lines):
        line = _PROGRAM_LABEL.sub("", line)
        if _STATEMENT_START.match(line):
            start = i
            lines[i] = line
            break
    if start is None:
        return None
    end = None
    for i in range(len(lines) - 1, start - 1, -1):
        if lines[i].rstrip().endswith(")"):
            end = i
            break
    if end is None:
        return None
    return "\n".join(lines[start : end + 1])


def program_blocks(answer: str) -> list[str]:
    """The fenced blocks of an answer that call `stage(` (each one a whole program, or a
    part of one), in order."""
    return [body for _, body in _fenced_blocks(answer or "")
            if body.strip() and re.search(r"\bstage\s*\(", body)]


def extract_program(answer: str) -> str | None:
    """The program text in a model's answer, or None when there is none.

    Args:
        answer: the text of the model's reply.

    Returns:
        The program (leading/trailing blank lines removed; inner text untouched), or None
        when the answer holds no fenced block and no line that starts a statement.
    """
    if not answer or not answer.strip():
        return None
    blocks = [(tag, body) for tag, body in _fenced_blocks(answer) if body.strip()]
    if blocks:
        with_stage = [b for b in blocks if re.search(r"\bstage\s*\(", b[1])]
        candidates = with_stage or blocks
        tagged = [b for b in candidates if b[0] == "dsl"]
        body = (tagged or candidates)[-1][1]
        return body.strip("\n").rstrip() or None
    program = _unfenced_program(answer)
    return program.strip("\n").rstrip() if program else None
