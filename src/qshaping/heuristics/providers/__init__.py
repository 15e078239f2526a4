"""Heuristic providers: who writes the heuristic program, named by a spec string.

Spec grammar (``--heuristic SPEC`` / ``--provider SPEC``)::

    spec   := "openai" [":" MODEL]        any OpenAI-compatible endpoint (MODEL may contain ':', e.g. qwen2.5:7b)
            | "local" [":" GGUF_PATH]     llama.cpp in-process on 127.0.0.1; SmolLM2-135M by default
            | "file:" PATH                a person's program written from the template
            | "library"                   the reference program shipped for the task
            | "replay:" DIR               the replies recorded in DIR by an earlier ``generate --out DIR``
            | "corrupt:" KIND ":" spec    a deliberately wrong version of another provider's programs
    KIND   := "flip" | "swap" | "random" | "scale=" FLOAT

Examples: ``openai:gpt-4o-mini``, ``openai:deepseek-chat`` with ``--base-url https://api.deepseek.com/v1``,
``local``, ``file:my_heuristic.py``, ``corrupt:flip:library``, ``corrupt:scale=10:openai:gpt-4o``.
"""

from __future__ import annotations

import os
from typing import Optional, Union

from qshaping.heuristics.providers.base import Generation, Provider, ProviderError, sum_usage
from qshaping.heuristics.providers.cache import ResponseCache, default_cache_dir
from qshaping.heuristics.providers.corrupt import Corruption, CorruptProvider, corrupt_program, parse_corruption
from qshaping.heuristics.providers.openai_compat import OpenAIProvider
from qshaping.heuristics.providers.static import FileProvider, LibraryProvider, ReplayProvider

SPEC_HELP = ("openai[:MODEL] | local[:GGUF] | file:PATH | library | replay:DIR | "
             "corrupt:{flip,swap,random,scale=F}:SPEC")


def parse_provider_spec(spec: str, *, base_url: Optional[str] = None, model: Optional[str] = None,
                        api_key: Optional[str] = None, temperature: Optional[float] = None,
                        timeout: Optional[float] = None, max_tokens: Optional[int] = None,
                        max_retries: int = 2, cache_dir: Union[str, os.PathLike, None] = None,
                        use_cache: bool = True) -> Provider:
    """The provider a spec names (see the module docstring); LLM settings apply to ``openai`` and ``local``.

    ``model`` overrides the ``openai:MODEL`` part only when the spec names no model. Raises
    :class:`ProviderError` for an unknown or malformed spec (and for ``local`` without its extras).
    """
    spec = (spec or "").strip()
    head, _, rest = spec.partition(":")
    llm = dict(temperature=temperature, timeout=timeout, max_tokens=max_tokens, cache_dir=cache_dir,
               use_cache=use_cache)
    if head == "openai":
        return OpenAIProvider(rest or model, base_url=base_url, api_key=api_key, max_retries=max_retries,
                              **llm)
    if head == "local":
        from qshaping.heuristics.providers.local import LocalLlamaProvider

        return LocalLlamaProvider(rest or None, **llm)
    if head == "file":
        if not rest:
            raise ProviderError("file: needs a path, e.g. --heuristic file:my_heuristic.py")
        return FileProvider(rest)
    if head == "library" and not rest:
        return LibraryProvider()
    if head == "replay":
        if not rest:
            raise ProviderError("replay: needs the folder of a recorded run, e.g. replay:runs/heuristics")
        return ReplayProvider(rest)
    if head == "corrupt":
        kind, _, inner = rest.partition(":")
        if not kind or not inner:
            raise ProviderError(f"{spec!r}: use corrupt:KIND:SPEC, e.g. corrupt:flip:library")
        inner_provider = parse_provider_spec(inner, base_url=base_url, model=model, api_key=api_key,
                                             max_retries=max_retries, **llm)
        return CorruptProvider(parse_corruption(kind), inner_provider)
    raise ProviderError(f"unknown heuristic provider {spec!r}; use {SPEC_HELP}")


__all__ = ["Corruption", "CorruptProvider", "FileProvider", "Generation", "LibraryProvider", "OpenAIProvider",
           "Provider", "ProviderError", "ReplayProvider", "ResponseCache", "SPEC_HELP", "corrupt_program",
           "default_cache_dir", "parse_corruption", "parse_provider_spec", "sum_usage"]
