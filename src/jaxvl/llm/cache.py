"""A response cache on disk: one JSON file per request.

A request is identified by the SHA-256 of a canonical JSON encoding (sorted keys, no
whitespace) of everything that determines what is asked: the model, the prompt version
and the prompt file's hash, the scene description, the instruction, the sampling settings
and the history of earlier attempts (each answer and the error it got). The same inputs
give the same key on any machine, so a repeated run replays every answer from disk, makes
no network call and takes the same path through the repair loop.

Files are `<root>/<key[:2]>/<key>.json` holding `{"key_data": ..., "response": ...}`;
the key data is stored to make a cache file readable and checkable. Writes go to a
temporary file in the same directory followed by `os.replace`, so a reader never sees a
half-written file and concurrent writers of one key leave one whole file.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any

from jaxvl import atomic

CACHE_FORMAT = 1


def default_cache_dir() -> Path:
    """`$JAXVL_CACHE_DIR/llm`, else `$XDG_CACHE_HOME/jaxvl/llm`, else `~/.cache/jaxvl/llm`."""
    if os.environ.get("JAXVL_CACHE_DIR"):
        return Path(os.environ["JAXVL_CACHE_DIR"]) / "llm"
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "jaxvl" / "llm"


def request_key(key_data: dict[str, Any]) -> str:
    """SHA-256 hex digest of the canonical JSON of `key_data` (JSON-serialisable)."""
    canonical = json.dumps(key_data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


class ResponseCache:
    """Answers of the API stored on disk under `root`, keyed by `request_key`."""

    def __init__(self, root: str | os.PathLike | None = None):
        self.root = Path(root) if root is not None else default_cache_dir()

    def path(self, key: str) -> Path:
        """The file that holds (or would hold) the response for `key`."""
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The stored response for `key`, or None when absent or unreadable.

        A corrupt file (cut short, edited, written by something else) counts as a miss, so
        the request is made again; it is first renamed to `<key>.json.unreadable` with a
        warning that names it, so nothing is lost and a run that then needs the API (and
        has no key) says why the cached answer was not used.
        """
        path = self.path(key)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (FileNotFoundError, NotADirectoryError):  # absent (or no cache folder at all)
            return None
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
            self._unreadable(path, f"{type(e).__name__}: {e}")
            return None
        if not isinstance(record, dict) or record.get("format") != CACHE_FORMAT:
            self._unreadable(path, f"not a cache record of format {CACHE_FORMAT}")
            return None
        # A file copied or moved under another request's name would answer that request.
        if record.get("key", key) != key or (
                "key_data" in record and request_key(record["key_data"]) != key):
            self._unreadable(path, "it is the record of another request (its key does not "
                                   "match its name)")
            return None
        response = record.get("response")
        if not isinstance(response, dict):
            self._unreadable(path, "its record holds no response")
            return None
        return response

    def discard(self, key: str, why: str) -> None:
        """Set the entry for `key` aside (as `get` does a corrupt file), with a warning:
        for a record that reads but holds no usable reply."""
        self._unreadable(self.path(key), why)

    @staticmethod
    def _unreadable(path: Path, why: str) -> None:
        """Set a cache file that cannot be read aside, with a warning that says so."""
        try:
            moved = atomic.set_aside(path)
        except OSError as e:  # a read-only cache: the warning still says what is wrong
            warnings.warn(f"LLM cache entry {path} cannot be read ({why}); asking again "
                          f"(it could not be set aside: {e.strerror})", stacklevel=3)
            return
        warnings.warn(f"LLM cache entry {path} cannot be read ({why}); set aside as "
                      f"{moved.name}, asking again", stacklevel=3)

    def put(self, key: str, key_data: dict[str, Any], response: dict[str, Any]) -> Path:
        """Store `response` for `key` atomically; returns the file written."""
        path = self.path(key)
        record = {"format": CACHE_FORMAT, "key": key, "key_data": key_data, "response": response}
        atomic.write_text(path, json.dumps(record, indent=1, sort_keys=True, ensure_ascii=False))
        return path
