"""A response cache of plain JSON files: a rerun hits it and needs no network; a user can inspect and ship it.

Layout: ``<cache_dir>/<key>.json``, one file per sample, where ``<key>`` is the SHA-256 of the canonical JSON of
the *key fields*: ``prompt_sha256``, ``model``, ``index`` (sample index), ``temperature``, ``feedback`` (the
conversation after the prompt, empty for a first answer) and ``endpoint`` (the server's URL: two servers can
serve different models under one name). Entries written before the endpoint was part of the key are still
read, by their old key, where the endpoint their request recorded is the one asked. Each file holds::

    {"version": 1, "key": ..., "key_fields": {...}, "request": {"messages": [...], "model": ..., ...},
     "reply": "<the model's message text>", "usage": {"prompt_tokens": ..., ...}, "created": "<ISO time>",
     "meta": {...}}

The directory is, in order: the ``cache_dir`` argument, ``$QSHAPING_CACHE_DIR``, ``$XDG_CACHE_HOME/qshaping/llm``,
``~/.cache/qshaping/llm``. Writes go to a temporary file in the same directory and are renamed into place, so a
reader never sees a half-written entry.
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

from qshaping.fileio import atomic_write_text

CACHE_VERSION = 1


def default_cache_dir() -> Path:
    """``$QSHAPING_CACHE_DIR``, else ``$XDG_CACHE_HOME/qshaping/llm``, else ``~/.cache/qshaping/llm``."""
    env = os.environ.get("QSHAPING_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "qshaping" / "llm"


def normalise_endpoint(url: str) -> str:
    """An endpoint URL as the cache compares it (no trailing slash)."""
    return str(url).rstrip("/")


def key_fields(prompt_sha256: str, model: str, index: int, temperature: float,
               feedback: Optional[Sequence[Mapping[str, str]]] = None,
               endpoint: Optional[str] = None) -> dict[str, Any]:
    """The fields a cache key is made of, normalised (temperature as float, feedback as role/content pairs).

    ``endpoint`` None gives the key of entries written before the endpoint was a key field."""
    fields = {
        "prompt_sha256": prompt_sha256,
        "model": model,
        "index": int(index),
        "temperature": float(temperature),
        "feedback": [{"role": str(m["role"]), "content": str(m["content"])} for m in (feedback or ())],
    }
    if endpoint is not None:
        fields["endpoint"] = normalise_endpoint(endpoint)
    return fields


def cache_key(fields: Mapping[str, Any]) -> str:
    """Hex SHA-256 of the canonical JSON of ``fields`` (see :func:`key_fields`)."""
    blob = json.dumps(fields, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


class ResponseCache:
    """Cached replies, one JSON file per (prompt, model, sample index, temperature, feedback)."""

    def __init__(self, directory: Union[str, Path, None] = None) -> None:
        self.directory = Path(directory).expanduser() if directory else default_cache_dir()

    def path(self, key: str) -> Path:
        """The file of one key."""
        return self.directory / f"{key}.json"

    def get(self, key: str) -> Optional[dict[str, Any]]:
        """The entry for ``key``, or None when absent or unreadable (a corrupt file counts as a miss)."""
        try:
            entry = json.loads(self.path(key).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if not isinstance(entry, dict) or not isinstance(entry.get("reply"), str):
            return None
        return entry

    def put(self, key: str, fields: Mapping[str, Any], request: Mapping[str, Any], reply: str,
            usage: Mapping[str, Any], meta: Optional[Mapping[str, Any]] = None) -> Path:
        """Store one reply atomically and return its file."""
        entry = {
            "version": CACHE_VERSION,
            "key": key,
            "key_fields": dict(fields),
            "request": dict(request),
            "reply": reply,
            "usage": dict(usage),
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "meta": dict(meta or {}),
        }
        path = self.path(key)
        atomic_write_text(path, json.dumps(entry, indent=2, ensure_ascii=False) + "\n")
        return path


__all__ = ["CACHE_VERSION", "ResponseCache", "cache_key", "default_cache_dir", "key_fields", "normalise_endpoint"]
