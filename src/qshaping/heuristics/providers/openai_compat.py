"""Any OpenAI-compatible chat-completions endpoint (OpenAI, DeepSeek, Gemini's OpenAI endpoint, vLLM, ollama,
llama.cpp's server) through the official ``openai`` client.

Settings come from arguments, else environment variables, else defaults:

=============  =========================  ==========================================================
setting        environment variable       default
=============  =========================  ==========================================================
base URL       ``OPENAI_BASE_URL``        OpenAI's own (``https://api.openai.com/v1``)
API key        ``OPENAI_API_KEY``         none for OpenAI (an error says so); a placeholder elsewhere
model          ``QSHAPING_LLM_MODEL``     :data:`DEFAULT_MODEL`
temperature    ``QSHAPING_LLM_TEMPERATURE`` :data:`DEFAULT_TEMPERATURE`
timeout (s)    ``QSHAPING_LLM_TIMEOUT``   :data:`DEFAULT_TIMEOUT_S`
max tokens     ``QSHAPING_LLM_MAX_TOKENS`` not sent (the server's default)
=============  =========================  ==========================================================

K samples go out as one request with ``n=K``; when the server rejects ``n`` (llama.cpp answers 400) or returns
fewer choices (some servers ignore ``n``), the rest are asked for one request at a time. Every reply is cached
(:mod:`~qshaping.heuristics.providers.cache`) per sample, so a rerun needs no network and no API key.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union
from urllib.parse import urlparse

from qshaping.heuristics.prompt import Message, Prompt
from qshaping.heuristics.providers.base import (ZERO_USAGE, Generation, Provider, ProviderError, check_n,
                                                 code_from_reply, usage_dict)
from qshaping.heuristics.providers.cache import ResponseCache, cache_key, key_fields, normalise_endpoint

DEFAULT_MODEL = "gpt-4o-mini"
DEFAULT_TEMPERATURE = 0.7
DEFAULT_TIMEOUT_S = 120.0
OPENAI_DEFAULT_URL = "https://api.openai.com/v1"
LOCAL_PLACEHOLDER_KEY = "not-needed"


def _env_float(name: str) -> Optional[float]:
    """A float environment variable, or None when unset; a clear error when it is not a number."""
    raw = os.environ.get(name)
    if raw is None or not raw.strip():
        return None
    try:
        return float(raw)
    except ValueError:
        raise ProviderError(f"{name}={raw!r} is not a number") from None


def _is_openai_url(base_url: Optional[str]) -> bool:
    """Whether requests go to OpenAI itself (which needs a real API key)."""
    return base_url is None or (urlparse(base_url).hostname or "").endswith("api.openai.com")


@dataclass(frozen=True)
class _Reply:
    """One choice of one API call."""

    content: str
    finish_reason: Optional[str]
    usage: dict[str, int]
    call: int
    first_of_call: bool
    latency_s: float


class OpenAIProvider(Provider):
    """Heuristic programs from an OpenAI-compatible chat-completions endpoint, with a per-sample reply cache.

    Args:
        model: model name (else ``$QSHAPING_LLM_MODEL``, else :data:`DEFAULT_MODEL`).
        base_url: endpoint ending in ``/v1`` (else ``$OPENAI_BASE_URL``, else OpenAI's).
        api_key: else ``$OPENAI_API_KEY``; servers other than OpenAI get a placeholder when there is none.
        temperature: sampling temperature (else ``$QSHAPING_LLM_TEMPERATURE``, else 0.7).
        timeout: seconds per request (else ``$QSHAPING_LLM_TIMEOUT``, else 120).
        max_tokens: completion token limit sent with each request (else ``$QSHAPING_LLM_MAX_TOKENS``, else none).
        max_retries: the ``openai`` client's own retries on 429/5xx/connection errors.
        seed: when set, single-sample requests send ``seed + index`` (servers that honour it reproduce samples).
        cache_dir: the reply cache's directory (see :func:`~qshaping.heuristics.providers.cache.default_cache_dir`).
        use_cache: False to neither read nor write the cache.
        spec: the provider spec to record (default ``openai:<model>``).
    """

    accepts_feedback = True

    def __init__(self, model: Optional[str] = None, *, base_url: Optional[str] = None,
                 api_key: Optional[str] = None, temperature: Optional[float] = None,
                 timeout: Optional[float] = None, max_tokens: Optional[int] = None, max_retries: int = 2,
                 seed: Optional[int] = None, cache_dir: Union[str, os.PathLike, None] = None,
                 use_cache: bool = True, spec: Optional[str] = None) -> None:
        self.model = model or os.environ.get("QSHAPING_LLM_MODEL") or DEFAULT_MODEL
        self.base_url = base_url or os.environ.get("OPENAI_BASE_URL") or None
        self._api_key = api_key or os.environ.get("OPENAI_API_KEY") or None
        self.temperature = self._first_float(temperature, "QSHAPING_LLM_TEMPERATURE", DEFAULT_TEMPERATURE)
        self.timeout = self._first_float(timeout, "QSHAPING_LLM_TIMEOUT", DEFAULT_TIMEOUT_S)
        env_max = _env_float("QSHAPING_LLM_MAX_TOKENS")
        self.max_tokens = max_tokens if max_tokens is not None else (int(env_max) if env_max else None)
        self.max_retries = int(max_retries)
        self.seed = seed
        self.cache = ResponseCache(cache_dir) if use_cache else None
        self.spec = spec or f"openai:{self.model}"
        self._client_obj: Any = None
        self._n_supported = True
        self._calls = 0

    @staticmethod
    def _first_float(value: Optional[float], env: str, default: float) -> float:
        """``value``, else the environment variable ``env``, else ``default``."""
        if value is not None:
            return float(value)
        from_env = _env_float(env)
        return default if from_env is None else from_env

    @property
    def url(self) -> str:
        """The endpoint requests go to, for messages and records."""
        return self.base_url or OPENAI_DEFAULT_URL

    def describe(self) -> dict[str, Any]:
        """Spec, model, endpoint and sampling settings (the API key is never included)."""
        return {**super().describe(), "base_url": self.url, "temperature": self.temperature,
                "timeout_s": self.timeout, "max_tokens": self.max_tokens, "seed": self.seed,
                "cache_dir": str(self.cache.directory) if self.cache else None}

    # ------------------------------------------------------------------------------------------ the client
    def _client(self) -> Any:
        """The ``openai.OpenAI`` client, made at the first request that the cache cannot answer."""
        if self._client_obj is None:
            import openai

            key = self._api_key
            if key is None:
                if _is_openai_url(self.base_url):
                    raise ProviderError(
                        "no API key for OpenAI: set OPENAI_API_KEY or pass --api-key; for another "
                        "OpenAI-compatible server (DeepSeek, Gemini, vLLM, ollama, llama.cpp) also set "
                        "--base-url or OPENAI_BASE_URL; `--heuristic local` needs no key at all")
                key = LOCAL_PLACEHOLDER_KEY
            self._client_obj = openai.OpenAI(api_key=key, base_url=self.base_url, timeout=self.timeout,
                                             max_retries=self.max_retries)
        return self._client_obj

    def close(self) -> None:
        """Close the HTTP client (if one was made)."""
        if self._client_obj is not None:
            try:
                self._client_obj.close()
            finally:
                self._client_obj = None

    def _where(self) -> str:
        """The endpoint as error messages name it."""
        return f"the server at {self.url}"

    def _error(self, exc: Exception, prompt_chars: Optional[int] = None) -> ProviderError:
        """A :class:`ProviderError` that says what to fix, for an ``openai`` exception (``prompt_chars``: the
        length of the messages sent, named when the server says the prompt does not fit its context)."""
        import openai

        where = self._where()
        detail = getattr(exc, "message", None) or str(exc)
        if isinstance(exc, openai.AuthenticationError):
            return ProviderError(f"{where} rejected the API key (401: {detail}): set OPENAI_API_KEY or pass "
                                 f"--api-key with a valid key for this server")
        if isinstance(exc, openai.PermissionDeniedError):
            return ProviderError(f"{where} refused access (403: {detail}): check that the API key may use "
                                 f"model {self.model!r}")
        if isinstance(exc, openai.NotFoundError):
            return ProviderError(f"{where} answered 404 ({detail}): check the model name ({self.model!r}; "
                                 f"--model or QSHAPING_LLM_MODEL) and that --base-url ends in /v1")
        if isinstance(exc, openai.RateLimitError):
            return ProviderError(f"{where} is rate-limiting or out of quota (429: {detail}): wait, lower "
                                 f"--samples, or check the account's quota")
        if isinstance(exc, openai.APITimeoutError):
            return ProviderError(f"no answer from {where} within {self.timeout:g} s: raise --timeout "
                                 f"(QSHAPING_LLM_TIMEOUT) or check that the server is not overloaded")
        if isinstance(exc, openai.APIConnectionError):
            return ProviderError(f"could not connect to {where} ({detail}): is the server running? check "
                                 f"--base-url / OPENAI_BASE_URL and the network")
        if isinstance(exc, openai.BadRequestError):
            hint = ""
            if any(w in detail.lower() for w in ("context", "too long", "exceed", "n_ctx")):
                size = f" ({prompt_chars:,} characters)" if prompt_chars else ""
                hint = (f"; the prompt{size} may be longer than the model's context: use a model with a longer "
                        "context, or shorten the prompt (--max-config-chars trims the configuration file in it; "
                        "`qshaping heuristics prompt --task ...` prints it)")
            return ProviderError(f"{where} rejected the request (400: {detail}){hint}")
        if isinstance(exc, openai.APIStatusError):
            return ProviderError(f"{where} answered {exc.status_code}: {detail}")
        return ProviderError(f"request to {where} failed: {type(exc).__name__}: {detail}")

    def _call(self, messages: list[dict[str, str]], n: int, seed: Optional[int]) -> list[_Reply]:
        """One chat-completions request for ``n`` choices (``n`` is only sent when > 1)."""
        import openai

        kwargs: dict[str, Any] = {"model": self.model, "messages": messages, "temperature": self.temperature}
        if n > 1:
            kwargs["n"] = n
        if self.max_tokens:
            kwargs["max_tokens"] = int(self.max_tokens)
        if seed is not None:
            kwargs["seed"] = int(seed)
        client = self._client()
        start = time.monotonic()
        try:
            response = client.chat.completions.create(**kwargs)
        except openai.BadRequestError as exc:
            if n > 1:
                raise _NRejected() from exc
            raise self._error(exc, sum(len(m["content"]) for m in messages)) from None
        except openai.OpenAIError as exc:
            raise self._error(exc) from None
        latency = time.monotonic() - start
        self._calls += 1
        choices = list(getattr(response, "choices", None) or [])
        if not choices:
            raise ProviderError(f"{self._where()} returned no choices for model {self.model!r}")
        usage = usage_dict(getattr(response, "usage", None))
        return [_Reply(content=(c.message.content if c.message is not None else None) or "",
                       finish_reason=getattr(c, "finish_reason", None),
                       usage=usage if i == 0 else dict(ZERO_USAGE), call=self._calls, first_of_call=i == 0,
                       latency_s=latency)
                for i, c in enumerate(choices[:n])]

    def _fetch(self, messages: list[dict[str, str]], indices: Sequence[int]) -> list[_Reply]:
        """One reply per index: one ``n=len(indices)`` request, topped up with single requests."""
        replies: list[_Reply] = []
        if len(indices) > 1 and self._n_supported:
            try:
                replies = self._call(messages, len(indices), None)
            except _NRejected:
                self._n_supported = False
        while len(replies) < len(indices):
            index = indices[len(replies)]
            seed = None if self.seed is None else self.seed + index
            replies += self._call(messages, 1, seed)
        return replies

    # ------------------------------------------------------------------------------------------ generate
    def generate(self, prompt: Prompt, n: int = 1, *, feedback: Optional[Sequence[Message]] = None,
                 first_index: int = 0, attempt: int = 0) -> list[Generation]:
        """``n`` samples, from the cache where possible, else from the endpoint (then cached)."""
        check_n(n, first_index)
        messages = prompt.messages(feedback)
        indices = list(range(first_index, first_index + n))
        fields = {i: key_fields(prompt.sha256, self.model, i, self.temperature, feedback, self.url) for i in indices}
        keys = {i: cache_key(fields[i]) for i in indices}
        out: dict[int, Generation] = {}
        for i in indices:
            entry = self._cached(keys[i], key_fields(prompt.sha256, self.model, i, self.temperature, feedback))
            if entry is not None:
                out[i] = self._generation(entry["reply"], i, attempt, usage_dict(entry.get("usage")), True,
                                          {"cache_key": keys[i], **dict(entry.get("meta") or {})})
        missing = [i for i in indices if i not in out]
        if missing:
            first_in_call: dict[int, int] = {}
            for i, reply in zip(missing, self._fetch(messages, missing)):
                first_in_call.setdefault(reply.call, i)
                meta = {"cache_key": keys[i], "finish_reason": reply.finish_reason, "base_url": self.url,
                        "latency_s": round(reply.latency_s, 3), "call": reply.call}
                if not reply.first_of_call:
                    meta["shared_with_index"] = first_in_call[reply.call]
                if self.cache:
                    request = {"messages": messages, "model": self.model, "temperature": self.temperature,
                               "max_tokens": self.max_tokens, "base_url": self.url}
                    self.cache.put(keys[i], fields[i], request, reply.content, reply.usage, meta)
                out[i] = self._generation(reply.content, i, attempt, reply.usage, False, meta)
        return [out[i] for i in indices]

    def _cached(self, key: str, legacy_fields: dict[str, Any]) -> Optional[dict[str, Any]]:
        """The cached entry for ``key``; else an entry under the key without the endpoint (written before the
        endpoint was a key field) whose request went to this provider's endpoint; else None."""
        if not self.cache:
            return None
        entry = self.cache.get(key)
        if entry is None:
            old = self.cache.get(cache_key(legacy_fields))
            request = old.get("request") if old else None
            if isinstance(request, dict) and normalise_endpoint(request.get("base_url", "")) == normalise_endpoint(self.url):
                entry = old
        return entry

    def _generation(self, reply: str, index: int, attempt: int, usage: dict[str, int], cached: bool,
                    meta: dict[str, Any]) -> Generation:
        """A :class:`Generation` with the code extracted from ``reply``."""
        code, why = code_from_reply(reply, self.function_name)
        return Generation(code=code, reply=reply, provider=self.spec, model=self.model, index=index,
                          attempt=attempt, usage=usage, cached=cached, extract_error=why, meta=meta)


class _NRejected(Exception):
    """The server refused a request with ``n`` > 1 (llama.cpp answers 400): fall back to single requests."""


__all__ = ["DEFAULT_MODEL", "DEFAULT_TEMPERATURE", "DEFAULT_TIMEOUT_S", "OpenAIProvider"]
