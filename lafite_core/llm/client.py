"""The HTTP side of an LLM teacher: ``POST /chat/completions`` to one or more OpenAI-compatible servers.

:meth:`ChatClient.post` answers one request body, in this order:

1. the response cache (:class:`ResponseCache`: keyed by the whole body, at temperature 0 only,
   at most ``cache_size`` responses, least recently used dropped first);
2. the circuit breakers (:class:`Breaker`, one per server): when all are open, fail at once;
3. up to ``retries`` + 1 attempts, each on the server with the fewest requests outstanding among
   those whose breaker is closed and that have not failed this request yet (:meth:`ChatClient.pick`);
   timeouts, connection errors, 429 and 5xx are retried after an exponential backoff with jitter
   (or the server's ``Retry-After``), unless another server can take the retry at once;
4. usage accounting: the response's prompt and completion tokens are added to the query's ``info``.

A request that still fails raises :class:`TeacherError` (its message holds no header and no key).
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import random
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from lafite_core.feedback.sources import MissingExtra
from lafite_core.llm.options import LLMOptions, read_api_key


class TeacherError(Exception):
    """A query failed (after retries); the message is safe to log (no headers, no key). ``refused``:
    the server refused the request itself (HTTP 4xx but 429, a body that is not JSON), so asking the
    same again would fail again; else it may pass another time (a timeout, 5xx, the server down)."""

    def __init__(self, message: str, refused: bool = False) -> None:
        super().__init__(message)
        self.refused = refused


def reply_message(data: Any, name: str) -> dict[str, Any]:
    """``choices[0].message`` of a Chat Completions response; :class:`TeacherError` when it has none."""
    try:
        message = data["choices"][0]["message"]
    except (KeyError, IndexError, TypeError):
        raise TeacherError(f"{name}: response has no choices[0].message: {json.dumps(data)[:200]}") from None
    if not isinstance(message, dict):
        raise TeacherError(f"{name}: choices[0].message is not an object")
    return message


def content_text(message: dict[str, Any]) -> str:
    """A reply message's text: ``content`` as a string, or the text of its parts when a server sends
    a list of them (``[{"type": "text", "text": ...}]``); ``""`` for none or anything else.

    Example:
        >>> content_text({"content": [{"type": "text", "text": "good "}, {"type": "text", "text": "move"}]})
        'good move'
    """
    content = message.get("content")
    if isinstance(content, list):
        return "".join(p["text"] for p in content if isinstance(p, dict) and isinstance(p.get("text"), str))
    return content if isinstance(content, str) else ""


class ResponseCache:
    """Responses by request, at most ``size`` of them: the least recently used go first.

    It is saved in ``resume.pt`` after every iteration, so the bound also holds after :meth:`load`.

    Example:
        >>> cache = ResponseCache(2)
        >>> cache.put("a", 1); cache.put("b", 2)
        >>> cache.get("a")   # "a" is used again, so "b" is now the least recently used
        1
        >>> cache.put("c", 3); list(cache.state())
        ['a', 'c']
        >>> cache.load({"x": 0, "y": 0, "z": 0}); list(cache.state())   # the bound holds after a resume too
        ['y', 'z']
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self._data: OrderedDict[str, Any] = OrderedDict()

    @staticmethod
    def key(body: dict[str, Any]) -> str:
        """The cache key of a request body (any change in it is another request)."""
        return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()

    def __contains__(self, key: str) -> bool:
        return key in self._data

    def __len__(self) -> int:
        return len(self._data)

    def get(self, key: str) -> Any:
        """The response stored under ``key`` (which must be in the cache), now the most recently used."""
        self._data.move_to_end(key)
        return self._data[key]

    def put(self, key: str, data: Any) -> None:
        self._data[key] = data
        self._trim()

    def state(self) -> dict[str, Any]:
        """The responses, least recently used first (what ``resume.pt`` stores)."""
        return dict(self._data)

    def load(self, state: dict[str, Any]) -> None:
        """Add saved responses (as the most recently used, in their order), then keep at most ``size``."""
        self._data.update(state)
        self._trim()

    def _trim(self) -> None:
        while len(self._data) > self.size:
            self._data.popitem(last=False)


@dataclass
class Breaker:
    """A server's circuit breaker: opens after ``failures`` consecutive failed queries, for ``cooldown_s``."""

    failures: int
    cooldown_s: float
    consecutive: int = 0
    open_until: float = 0.0

    def allow(self) -> bool:
        return time.monotonic() >= self.open_until

    def record(self, ok: bool) -> None:
        if ok:
            self.consecutive = 0
            return
        self.consecutive += 1
        if self.failures and self.consecutive >= self.failures:
            self.open_until = time.monotonic() + self.cooldown_s
            self.consecutive = 0


@dataclass
class Attempt:
    """What one POST came to: ``ok`` and the response's JSON, or the error and whether to retry it."""

    ok: bool
    data: Any = None
    error: str = ""
    retryable: bool = True
    retry_after: float | None = None
    """The server's ``Retry-After`` in seconds, when it sent one."""


class ChatClient:
    """A Chat Completions client over ``base_urls``, with cache, breakers, retries and accounting.

    Args:
        name: the teacher's source name, at the start of every error.
        opts: validated options (timeouts, retries, backoff, breaker, cache, concurrency, key).
        base_urls: the servers, each up to ``/v1``.

    The ``httpx.AsyncClient`` is made on first use (:meth:`open`, inside the event loop that uses
    it) and closed by :meth:`aclose`. ``counters`` counts requests, retries and cache hits.
    """

    def __init__(self, name: str, opts: LLMOptions, base_urls: list[str]) -> None:
        try:
            import httpx
        except ImportError:
            raise MissingExtra(name, "httpx", name.removeprefix("llm_")) from None
        self._httpx = httpx
        self.name = name
        self.opts = opts
        self.base_urls = base_urls
        key = read_api_key(opts)
        self._key = key or None  # only to blank it out of server text that echoes it
        self._rng = random.Random()  # backoff jitter: never the global generator a run's seeding owns
        self._headers = {"Content-Type": "application/json"}
        if key:
            self._headers["Authorization"] = f"Bearer {key}"
        self.cache = ResponseCache(opts.cache_size)
        self.breakers = {u: Breaker(opts.breaker_failures, opts.breaker_cooldown_s) for u in base_urls}
        self.outstanding = dict.fromkeys(base_urls, 0)
        self.counters = {"requests": 0, "retries": 0, "cache_hits": 0}
        self._client: Any = None

    # -- life cycle ------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._client is not None

    def open(self) -> None:
        """Make the HTTP client (once): at most ``concurrency`` connections, ``timeout_s`` per request.

        A request waiting for a free connection waits as long as it takes (``pool=None``): with
        questions of several steps in flight (``feedback.asynchronous``) that wait is the client's
        queue, not the server's slowness, and must not count as a timeout."""
        if self._client is None:
            n = self.opts.concurrency
            limits = self._httpx.Limits(max_connections=n, max_keepalive_connections=n)
            timeout = self._httpx.Timeout(self.opts.timeout_s, pool=None)
            self._client = self._httpx.AsyncClient(headers=self._headers, limits=limits, timeout=timeout)

    async def aclose(self) -> None:
        if self._client is not None:
            await self._client.aclose()
            self._client = None

    # -- requests --------------------------------------------------------------------------
    async def post(self, body: dict[str, Any], info: dict[str, Any]) -> Any:
        """The response to ``body``, from the cache or a server; :class:`TeacherError` when it fails.

        Adds the tokens used to ``info`` (and ``cache_hits``), and sets ``info["server"]`` to the
        server of the last attempt.
        """
        key = self._cache_key(body)
        if key is not None and key in self.cache:
            info["cache_hits"] += 1
            self.counters["cache_hits"] += 1
            return self.cache.get(key)
        if not any(b.allow() for b in self.breakers.values()):
            raise TeacherError(f"{self.name}: circuit open after repeated failures; retrying later")
        last, refused = "", False
        failed: set[str] = set()
        for attempt in range(self.opts.retries + 1):
            wait = self._backoff(attempt)
            url = self.pick(failed)
            if url is None:
                break
            info["server"] = url
            result = await self._attempt(url, body)
            if result.ok:
                self._account(result.data, info)
                for other in failed - {url}:  # a server that another rescued still failed this query
                    self.breakers[other].record(False)
                self.breakers[url].record(True)
                if key is not None and _has_message(result.data):  # a reply without one is never reused
                    self.cache.put(key, result.data)
                return result.data
            last, refused = result.error, not result.retryable
            failed.add(url)
            if refused:
                break
            if result.retry_after is not None:
                wait = min(self.opts.max_backoff_s, result.retry_after)
            if attempt < self.opts.retries:
                self.counters["retries"] += 1
                if self.pick(failed, fresh_only=True) is None:  # no other server to try at once: back off
                    await asyncio.sleep(wait)
        for url in failed:  # one failed query per server it failed on (single server: as before)
            self.breakers[url].record(False)
        raise TeacherError(f"{self.name}: {last}", refused=refused)

    def _cache_key(self, body: dict[str, Any]) -> str | None:
        """The key of ``body`` in the cache; ``None`` when responses are not cached (off, or temperature > 0)."""
        if self.opts.cache and self.opts.temperature == 0:
            return ResponseCache.key(body)
        return None

    def _backoff(self, attempt: int) -> float:
        """Seconds to wait after attempt ``attempt`` (from 0): doubling from ``backoff_s``, at most
        ``max_backoff_s``, times a random factor in [0.5, 1)."""
        return min(self.opts.max_backoff_s, self.opts.backoff_s * 2**attempt) * (0.5 + self._rng.random() / 2)

    async def _attempt(self, url: str, body: dict[str, Any]) -> Attempt:
        """One POST of ``body`` to ``url``. A 200 whose body is not JSON is a failure not retried."""
        httpx = self._httpx
        self.outstanding[url] += 1
        try:
            self.counters["requests"] += 1
            resp = await self._client.post(f"{url}/chat/completions", json=body)
        except httpx.TimeoutException:
            return Attempt(False, error=f"timed out after {self.opts.timeout_s} s")
        except httpx.TransportError as exc:
            return Attempt(False, error=f"connection failed ({type(exc).__name__})")
        finally:
            self.outstanding[url] -= 1
        if resp.status_code == 200:
            try:
                return Attempt(True, data=resp.json())
            except ValueError:
                return Attempt(False, error=f"malformed JSON from server: {self._scrub(resp.text)}", retryable=False)
        error = f"HTTP {resp.status_code}: {self._scrub(resp.text)}"
        if resp.status_code != 429 and resp.status_code < 500:
            return Attempt(False, error=error, retryable=False)
        return Attempt(False, error=error, retry_after=_seconds(resp.headers.get("retry-after")))

    def _scrub(self, text: str) -> str:
        """The start of a server's text for an error, with the API key blanked if the server echoed it."""
        if self._key:
            text = text.replace(self._key, "***")
        return repr(text[:120])

    def _account(self, data: Any, info: dict[str, Any]) -> None:
        """Add the response's token usage to ``info`` (a count that is not a number counts 0)."""
        usage = data.get("usage") if isinstance(data, dict) else None
        for k in ("prompt_tokens", "completion_tokens"):
            n = usage.get(k) if isinstance(usage, dict) else None
            info[k] += int(n) if isinstance(n, (int, float)) and not isinstance(n, bool) else 0

    def pick(self, failed: set[str], fresh_only: bool = False) -> str | None:
        """The server for the next attempt: one whose breaker is closed and that has not failed this
        query (else, unless ``fresh_only``, one that has), with the fewest requests outstanding."""
        open_ = [u for u in self.base_urls if self.breakers[u].allow()]
        fresh = [u for u in open_ if u not in failed]
        pool = fresh or ([] if fresh_only else open_)
        return min(pool, key=lambda u: self.outstanding[u]) if pool else None

    async def models(self, url: str) -> tuple[int, list[Any]]:
        """``GET {url}/models``: the status code and the model ids listed (none when the body lists none).

        Raises :class:`TimeoutError` when the server does not answer within ``timeout_s``, and
        :class:`ConnectionError` (with the transport error's class name) when none answers.
        """
        httpx = self._httpx
        try:
            resp = await self._client.get(f"{url}/models")
        except httpx.TimeoutException:
            raise TimeoutError(f"no answer within {self.opts.timeout_s} s") from None
        except httpx.TransportError as exc:
            raise ConnectionError(type(exc).__name__) from None
        served: list[Any] = []
        if resp.status_code == 200:
            try:
                served = [m.get("id") for m in resp.json().get("data", []) if isinstance(m, dict)]
            except (ValueError, AttributeError):
                served = []
        return resp.status_code, served

    # -- what a resumed run keeps ------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        # the response cache (no key or headers in it) and counters survive a resume
        return {"cache": self.cache.state(), "counters": dict(self.counters)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.cache.load(state.get("cache", {}))
        self.counters.update(state.get("counters", {}))


def _seconds(value: str | None) -> float | None:
    """A ``Retry-After`` header in seconds; ``None`` when absent or not a number (an HTTP date)."""
    if not value:
        return None
    try:
        return float(value)
    except ValueError:
        return None


def _has_message(data: Any) -> bool:
    try:
        reply_message(data, "")
    except TeacherError:
        return False
    return True
