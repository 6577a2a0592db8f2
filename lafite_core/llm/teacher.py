"""The LLM teacher machinery every backend shares; a backend adds only its transport details.

One :class:`LLMTeacher` query is a short chat: the static prompts first (scene observer, then
motion evaluator, so that servers reuse the cached prefix), then the scene text. The model may
call tools (natively, or by writing ``distance(gripper, cube)`` in the text protocol); the core
runs them on the transition's geometry and answers. Its final reply is parsed by the
``parse_verdict`` hook. All queries of a step go out concurrently; failures (timeouts, 429/5xx
after retries, garbage) give a neutral verdict with ``error`` set, never an exception.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import logging
import os
import random
import re
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lafite_core.describe import describe_transition
from lafite_core.examples import draw_examples, format_examples, load_examples
from lafite_core.sources import FeedbackSource, MissingExtra, TeacherUnavailable
from lafite_core.tasks import TaskSpec
from lafite_core.tools import ToolSpec
from lafite_core.values import Query, SceneState, Verdict
from lafite_core.verdicts import answer_probabilities

log = logging.getLogger("lafite.llm")

ANSWERS = ("good move", "bad move")
GRAMMAR = 'root ::= "good move" | "bad move"'
NO_LOGPROBS = (
    "the server returned no log-probabilities; verdict: logprobs needs a server that supports "
    "logprobs/top_logprobs (OpenAI, vLLM, llama.cpp), else use verdict: text"
)
IMAGE_MODES = ("none", "first_last", "all")
_TEXT_CALL = re.compile(r"\b([A-Za-z_]\w*)\(\s*([^()]*?)\s*\)")


@dataclass
class LLMOptions:
    """``feedback.options`` of an LLM source (validated; unknown keys are errors)."""

    model: str = "judge"
    base_url: str | list[str] | None = None
    """Server URL up to ``/v1``; default from ``OPENAI_BASE_URL``, else the backend's default. A list
    spreads the queries over several servers (least outstanding requests first; a failing one is
    left out for ``breaker_cooldown_s``)."""
    api_key_env: str = "OPENAI_API_KEY"
    """Environment variable that holds the API key (keys never go into configs)."""
    key_file: str | None = None
    """File whose content is the API key (used when the environment variable is unset)."""
    temperature: float = 0.0
    max_tokens: int = 48
    concurrency: int = 16
    timeout_s: float = 30.0
    retries: int = 3
    backoff_s: float = 0.5
    max_backoff_s: float = 8.0
    breaker_failures: int = 8
    """Consecutive failed queries that open the circuit breaker."""
    breaker_cooldown_s: float = 15.0
    cache: bool = True
    """Reuse responses to identical requests (only at temperature 0)."""
    cache_size: int = 4096
    """Most responses the cache keeps (the least recently used go first); it is saved in ``resume.pt``."""
    tools: str = "text"
    """``native`` (OpenAI tool calls), ``text`` (the model writes ``distance(a, b)``) or ``none``."""
    max_tool_rounds: int = 2
    constrain: str = "none"
    """Force the final answer: ``none``, ``grammar`` (llama.cpp), ``structured_outputs`` (vLLM)."""
    samples: int = 1
    """Self-consistency: answers drawn per query (needs ``temperature`` > 0); the majority verdict wins."""
    min_agreement: float = 0.5
    """With ``samples`` > 1: abstain (0) unless this fraction of the samples agree on the winning sign."""
    verdict: str = "text"
    """How the answer becomes a verdict: ``text`` (``parse_verdict`` on the reply) or ``logprobs``
    (P(good move) vs P(bad move) at the answer's first distinguishing token)."""
    min_margin: float = 0.2
    """With ``verdict: logprobs``: abstain (0) unless P(good) and P(bad) differ by more than this."""
    top_logprobs: int = 20
    """With ``verdict: logprobs``: alternatives the server returns per token (1-20)."""
    examples: int = 0
    """Worked examples in the static prompt: scripted transitions judged by the rule oracle, drawn
    once per run (:mod:`lafite_core.examples`); 0: none."""
    examples_file: str | None = None
    """Your own examples instead: a YAML list of ``{scene, answer, reason}`` (the first ``examples``
    of them when ``examples`` > 0)."""
    images: str = "none"
    """Camera frames in the question, for vision-language servers: ``none`` (text only),
    ``first_last`` (the reference state's frame and the latest) or ``all`` (the clip, at most
    ``max_images`` frames evenly spaced). Sent as base64 PNG ``image_url`` parts; turns on rendering."""
    max_images: int = 8
    """With ``images: all``: most frames per question (the first and the latest always among them)."""
    price_prompt_per_1k: float = 0.0
    price_completion_per_1k: float = 0.0
    extra_body: dict[str, Any] = field(default_factory=dict)
    """Added to every request body (e.g. ``{"top_p": 1}``)."""

    @classmethod
    def from_dict(cls, where: str, options: dict[str, Any]) -> LLMOptions:
        """Validate ``options``; every error names the option, the value and what is valid."""
        if "api_key" in options:
            env = options.get("api_key_env", "OPENAI_API_KEY")
            raise ValueError(
                f"{where}.api_key: keys are never read from configs; set the {env} environment variable"
                " or point key_file at a file"
            )
        valid = {f.name: f for f in fields(cls)}
        defaults = cls()
        kwargs: dict[str, Any] = {}
        for key, value in options.items():
            if key == "base_url" and isinstance(value, list):
                if not value or not all(isinstance(u, str) and u for u in value):
                    raise ValueError(
                        f"{where}.base_url: expected a URL or a non-empty list of URLs, received {value!r}"
                    )
                kwargs[key] = list(value)
                continue
            if key not in valid:
                raise ValueError(f"{where}: unknown option {key!r}; valid options are {sorted(valid)}")
            want = type(getattr(defaults, key))
            if key in ("base_url", "key_file", "examples_file"):
                want = str
            ok = isinstance(value, want) and not (isinstance(value, bool) and want is not bool)
            if want is float and isinstance(value, int) and not isinstance(value, bool):
                value, ok = float(value), True
            if value is None and key in ("base_url", "key_file", "examples_file"):
                ok = True
            if not ok:
                raise ValueError(f"{where}.{key}: expected {want.__name__}, received {value!r}")
            kwargs[key] = value
        opts = cls(**kwargs)
        choices = {
            "tools": ("native", "text", "none"),
            "constrain": ("none", "grammar", "structured_outputs"),
            "verdict": ("text", "logprobs"),
            "images": IMAGE_MODES,
        }
        for key, allowed in choices.items():
            if getattr(opts, key) not in allowed:
                raise ValueError(f"{where}.{key}: expected one of {list(allowed)}, received {getattr(opts, key)!r}")
        for key in ("concurrency", "max_tokens", "cache_size", "samples", "max_images"):
            if getattr(opts, key) < 1:
                raise ValueError(f"{where}.{key}: must be >= 1, received {getattr(opts, key)!r}")
        for key in ("timeout_s", "retries", "max_tool_rounds", "backoff_s", "breaker_failures", "examples"):
            if getattr(opts, key) < 0:
                raise ValueError(f"{where}.{key}: must be >= 0, received {getattr(opts, key)!r}")
        if opts.samples > 1 and opts.temperature <= 0:
            raise ValueError(
                f"{where}.samples: {opts.samples} samples at temperature {opts.temperature} would all agree; "
                "set temperature > 0 (e.g. 0.7) or samples: 1"
            )
        for key in ("min_agreement", "min_margin"):
            if not 0 <= getattr(opts, key) <= 1:
                raise ValueError(f"{where}.{key}: must be in [0, 1], received {getattr(opts, key)!r}")
        if not 1 <= opts.top_logprobs <= 20:
            raise ValueError(f"{where}.top_logprobs: must be in [1, 20], received {opts.top_logprobs!r}")
        return opts


def pick_frames(frames: tuple[Any, ...] | list[Any], mode: str, most: int = 8) -> list[Any]:
    """The frames a question shows: none, the first and the last, or at most ``most`` evenly spaced.

    Example:
        >>> pick_frames(list(range(10)), "first_last"), pick_frames(list(range(10)), "all", 4)
        ([0, 9], [0, 3, 6, 9])
    """
    if mode == "none" or not frames:
        return []
    if len(frames) == 1:
        return [frames[0]]
    if mode == "first_last":
        return [frames[0], frames[-1]]
    n = min(len(frames), max(2, most))
    return [frames[round(k * (len(frames) - 1) / (n - 1))] for k in range(n)]


def image_part(frame: Any) -> dict[str, Any]:
    """One frame as a Chat Completions image part (``image_url`` with a base64 PNG data URL)."""
    import base64
    import io

    import numpy as np
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="PNG")
    return {
        "type": "image_url",
        "image_url": {"url": "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()},
    }


def read_api_key(opts: LLMOptions) -> str | None:
    """The API key from the environment variable ``opts.api_key_env``, else from ``opts.key_file``."""
    key = os.environ.get(opts.api_key_env)
    if key:
        return key.strip()
    if opts.key_file:
        path = Path(opts.key_file).expanduser()
        if not path.is_file():
            raise ValueError(f"feedback.options.key_file: {str(path)!r} does not exist")
        return path.read_text(encoding="utf-8").strip() or None
    return None


def check_prompt(where: str, path: Path, text: str, task: TaskSpec, tools: dict[str, Any]) -> None:
    """A user's prompt file: placeholders must be known and tool calls must name the task's objects.

    Example:
        >>> from lafite_core.tasks import BUILTIN_TASKS
        >>> from lafite_core.tools import DISTANCE
        >>> lift = BUILTIN_TASKS["lift"]
        >>> check_prompt("p", Path("p.txt"), "e.g. distance(gripper, cub)", lift, {"distance": DISTANCE})
        Traceback (most recent call last):
        ...
        ValueError: p: p.txt line 1: distance(gripper, cub) names 'cub', not an object of task lift; ...
    """
    names = ["gripper", *task.objects]
    for n, line in enumerate(text.splitlines(), 1):
        for m in _TEXT_CALL.finditer(line):
            if m.group(1) not in tools:
                continue
            for arg in (a.strip().strip("'\"") for a in m.group(2).split(",") if a.strip()):
                if arg not in names and not arg.startswith("{"):
                    raise ValueError(
                        f"{where}: {path} line {n}: {m.group(0)} names {arg!r}, not an object of task {task.name}; "
                        f"valid objects are {names}"
                    )
    try:
        task.fill_prompt(text)
    except (KeyError, AttributeError, IndexError, ValueError) as exc:
        raise ValueError(
            f"{where}: {path}: bad placeholder ({type(exc).__name__}: {exc}); valid: {{task.reach}}, {{task.name}}, "
            "{objects}, {phases}, {grasp_rule}, {goal_rule}, {tools} (write {{ }} for a literal brace)"
        ) from None


class TeacherError(Exception):
    """A query failed (after retries); the message is safe to log (no headers, no key)."""


@dataclass
class _Breaker:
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


class LLMTeacher(FeedbackSource):
    """A teacher that asks an OpenAI-compatible chat server.

    Args:
        task: the task (its prompts and objects).
        options: validated :class:`LLMOptions`.
        tools: tools the model may call, by name (``register_tools`` hook).
        parse: ``parse(text) -> Verdict`` (the ``parse_verdict`` hook).
        name: source name written to every verdict.
        default_base_url: used when neither the options nor ``OPENAI_BASE_URL`` give one.
    """

    def __init__(
        self,
        task: TaskSpec,
        options: LLMOptions,
        tools: dict[str, ToolSpec],
        parse: Callable[[str], Verdict],
        name: str,
        default_base_url: str,
        prompts: dict[str, str] | None = None,
        examples: list[dict[str, str]] | None = None,
    ) -> None:
        try:
            import httpx
        except ImportError:
            raise MissingExtra(name, "httpx", name.removeprefix("llm_")) from None
        self._httpx = httpx
        self.name = name
        self.task = task
        self.opts = options
        self.tools = tools if options.tools != "none" else {}
        self.parse = parse
        self.prompts = dict(prompts or {})
        self.examples = list(examples or [])
        urls = options.base_url if isinstance(options.base_url, list) else [options.base_url or ""]
        self.base_urls = [(u or os.environ.get("OPENAI_BASE_URL") or default_base_url).rstrip("/") for u in urls]
        self.base_url = self.base_urls[0]
        key = read_api_key(options)
        self._headers = {"Content-Type": "application/json"}
        if key:
            self._headers["Authorization"] = f"Bearer {key}"
        self.system_prompt = self._system_prompt()
        self._cache: OrderedDict[str, dict] = OrderedDict()
        self._breakers = {u: _Breaker(options.breaker_failures, options.breaker_cooldown_s) for u in self.base_urls}
        self._outstanding = dict.fromkeys(self.base_urls, 0)
        self._loop = asyncio.new_event_loop()
        self._client: Any = None
        self.counters = {"requests": 0, "retries": 0, "cache_hits": 0}
        self.wants_frames = options.images != "none"
        self._n_supported: bool | None = None
        """Whether the server honours the API's ``n`` (self-consistency in one request); None: not tried yet."""

    # -- prompts ---------------------------------------------------------------------------
    def _system_prompt(self) -> str:
        tools_text = ""
        if self.opts.tools == "text" and self.tools:
            calls = "; ".join(
                f"{t.name}({', '.join(t.parameters.get('properties', {}))}): {t.description}"
                for t in self.tools.values()
            )
            tools_text = (
                f"Tools: {calls}. To use one, reply with only the call, e.g. distance(gripper, {self.task.reach}); "
                "you will get its result. Then answer."
            )
        elif self.opts.tools == "native" and self.tools:
            tools_text = "You may call the provided tools to measure the scene before you answer."
        parts = []
        for kind in ("observer", "evaluator"):
            path = self.prompts.get(kind)
            if path:
                p = Path(path).expanduser()
                if not p.is_file():
                    raise ValueError(f"feedback.prompts.{kind}: file {str(p)!r} not found")
                text = p.read_text(encoding="utf-8")
                check_prompt(f"feedback.prompts.{kind}", p, text, self.task, self.tools)
                parts.append(self.task.fill_prompt(text, tools_text))
            else:
                parts.append(self.task.prompt(kind, tools_text))
        if self.examples:
            parts.append(format_examples(self.examples))
        return "\n\n".join(parts)

    def messages(self, query: Query) -> list[dict[str, Any]]:
        ask = "Was the latest motion a good move or a bad move?"
        frames = pick_frames(query.transition.frames, self.opts.images, self.opts.max_images)
        if not frames:
            return [
                {"role": "system", "content": self.system_prompt},
                {"role": "user", "content": f"{query.scene_text}\n{ask}"},
            ]
        shown = "the camera image now"
        if len(frames) > 1:
            shown = f"{len(frames)} camera images of the motion, oldest first (the first at the reference state)"
        text = {"type": "text", "text": f"{query.scene_text}\nBelow: {shown}.\n{ask}"}
        return [
            {"role": "system", "content": self.system_prompt},
            {"role": "user", "content": [text, *(image_part(f) for f in frames)]},
        ]

    # -- transport hooks a backend may override ---------------------------------------------
    def constrain_body(self) -> dict[str, Any]:
        if self.opts.constrain == "grammar":
            return {"grammar": GRAMMAR}
        if self.opts.constrain == "structured_outputs":
            return {"structured_outputs": {"choice": list(ANSWERS)}}
        return {}

    def tool_schemas(self) -> list[dict[str, Any]]:
        return [
            {"type": "function", "function": {"name": t.name, "description": t.description, "parameters": t.parameters}}
            for t in self.tools.values()
        ]

    # -- the FeedbackSource API -------------------------------------------------------------
    def judge(self, queries: list[Query]) -> list[Verdict]:
        return self._run(self._judge_all(queries))

    def _run(self, coro: Any) -> Any:
        """Run ``coro`` on this teacher's own event loop, also when called inside a running one (a notebook)."""
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return self._loop.run_until_complete(coro)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1, thread_name_prefix="lafite-llm") as pool:
            return pool.submit(self._loop.run_until_complete, coro).result()

    def close(self) -> None:
        if self._client is not None:
            self._run(self._client.aclose())
            self._client = None
        if not self._loop.is_closed():
            self._loop.close()

    def state_dict(self) -> dict[str, Any]:
        # the response cache (no key or headers in it) and counters survive a resume
        return {"cache": dict(self._cache), "counters": dict(self.counters)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._cache.update(state.get("cache", {}))
        self._trim_cache()
        self.counters.update(state.get("counters", {}))

    def _trim_cache(self) -> None:
        while len(self._cache) > self.opts.cache_size:
            self._cache.popitem(last=False)

    def _ensure_client(self) -> None:
        if self._client is None:
            limits = self._httpx.Limits(
                max_connections=self.opts.concurrency, max_keepalive_connections=self.opts.concurrency
            )
            self._client = self._httpx.AsyncClient(headers=self._headers, limits=limits, timeout=self.opts.timeout_s)

    def check(self, probe: Query) -> None:
        """Before training: the server answers, serves ``model`` (when it lists models), and its
        answer to ``probe`` parses as good or bad move; else :class:`TeacherUnavailable`."""
        self._run(self._check(probe))

    async def _check(self, probe: Query) -> None:
        self._ensure_client()
        for url in self.base_urls:
            await self._check_server(url)
        if self.opts.images != "none" and not probe.transition.frames:
            probe = _with_test_frames(probe)
        verdict = await self._sample_one(probe)
        where = f"{self.name} at {self.base_url} (model {self.opts.model!r})"
        fix = "or set feedback.check: false to train without this check"
        if verdict.error and self.opts.images != "none" and "HTTP 4" in verdict.error:
            raise TeacherUnavailable(
                f"{where}: the server rejected a question with images ({verdict.error}); serve a vision-language "
                f'model (docs/llm.md, "Images") or set feedback.options.images: none {fix}'
            )
        if verdict.error:
            raise TeacherUnavailable(f"{where}: a test query failed: {verdict.error}; {fix}")
        if verdict.score == 0:
            raise TeacherUnavailable(
                f"{where}: the answer to a test query is neither good nor bad move: {verdict.text[:80]!r}; "
                f"raise feedback.options.max_tokens, set constrain, or check the prompts {fix}"
            )

    async def _check_server(self, url: str) -> None:
        httpx = self._httpx
        where = f"{self.name} at {url} (model {self.opts.model!r})"
        fix = "or set feedback.check: false to train without this check"
        try:
            resp = await self._client.get(f"{url}/models")
        except httpx.TimeoutException:
            raise TeacherUnavailable(
                f"{where}: no answer within {self.opts.timeout_s} s; start the server, "
                f"fix feedback.options.base_url {fix}"
            ) from None
        except httpx.TransportError as exc:
            raise TeacherUnavailable(
                f"{where}: no server answers ({type(exc).__name__}); start it, fix feedback.options.base_url {fix}"
            ) from None
        if resp.status_code in (401, 403):
            raise TeacherUnavailable(
                f"{where}: the server refused the API key (HTTP {resp.status_code}); set {self.opts.api_key_env} "
                f"or feedback.options.key_file {fix}"
            )
        if resp.status_code == 200:
            try:
                served = [m.get("id") for m in resp.json().get("data", []) if isinstance(m, dict)]
            except (ValueError, AttributeError):
                served = []
            if served and self.opts.model not in served:
                raise TeacherUnavailable(
                    f"{where}: the server does not serve this model; it serves {served[:8]}: "
                    f"set feedback.options.model {fix}"
                )

    async def _judge_all(self, queries: list[Query]) -> list[Verdict]:
        self._ensure_client()
        sem = asyncio.Semaphore(self.opts.concurrency)

        async def one(q: Query) -> Verdict:
            async with sem:
                return await self._judge_one(q)

        return list(await asyncio.gather(*(one(q) for q in queries)))

    async def _judge_one(self, q: Query) -> Verdict:
        if self.opts.samples == 1:
            return await self._sample_one(q)
        t0 = time.perf_counter()
        drawn: list[Verdict] = []
        if not self.tools and self._n_supported is not False:
            drawn = await self._sample_choices(q, self.opts.samples)
            self._n_supported = self._n_supported is not False and len(drawn) == self.opts.samples
        rest = self.opts.samples - len(drawn)
        drawn += await asyncio.gather(*(self._sample_one(q) for _ in range(rest)))
        return self.vote(drawn, time.perf_counter() - t0)

    def vote(self, drawn: list[Verdict], latency_s: float) -> Verdict:
        """Self-consistency: the majority sign of ``drawn``; 0 on a tie or below ``min_agreement``."""
        scores = [v.score for v in drawn]
        good, bad = scores.count(1), scores.count(-1)
        winner = 1 if good > bad else -1 if bad > good else 0
        agreement = max(good, bad) / len(drawn)
        score = winner if winner and agreement >= self.opts.min_agreement else 0
        info: dict[str, Any] = {"samples": scores, "agreement": agreement}
        for key in ("prompt_tokens", "completion_tokens", "tool_calls", "cache_hits", "llm_errors", "cost_usd"):
            total = sum(v.info.get(key, 0) for v in drawn)
            if total:
                info[key] = total
        errors = [v.error for v in drawn if v.error]
        return Verdict(
            score,
            text=" | ".join(v.text for v in drawn),
            source=self.name,
            latency_s=latency_s,
            error=errors[0] if len(errors) == len(drawn) else None,
            info=info,
        )

    async def _sample_one(self, q: Query) -> Verdict:
        t0 = time.perf_counter()
        info: dict[str, Any] = {"prompt_tokens": 0, "completion_tokens": 0, "tool_calls": 0, "cache_hits": 0}
        messages = self.messages(q)
        text = ""
        try:
            rounds = self.opts.max_tool_rounds if self.tools else 0
            for r in range(rounds + 1):
                final = r == rounds
                body: dict[str, Any] = {
                    "model": self.opts.model,
                    "messages": messages,
                    "temperature": self.opts.temperature,
                    "max_tokens": self.opts.max_tokens,
                    **self.opts.extra_body,
                }
                if self.opts.tools == "native" and self.tools and not final:
                    body["tools"] = self.tool_schemas()
                if final or not self.tools:
                    body.update(self.constrain_body())
                if self.opts.verdict == "logprobs":
                    body.update(logprobs=True, top_logprobs=self.opts.top_logprobs)
                data = await self._post(body, info)
                message = self._message(data)
                calls = message.get("tool_calls") or []
                text = message.get("content") or ""
                if calls and not final:
                    messages = messages + [{"role": "assistant", "content": text, "tool_calls": calls}]
                    for call in calls:
                        messages.append(self._run_native_call(call, q.transition.after, info))
                    continue
                if self.opts.tools == "text" and not final:
                    m = _TEXT_CALL.search(text)
                    if m and m.group(1) in self.tools and self.parse(text).score == 0:
                        result = self._run_text_call(m.group(1), m.group(2), q.transition.after, info)
                        messages = messages + [
                            {"role": "assistant", "content": text},
                            {"role": "user", "content": f"{m.group(0)} = {result}\nNow answer: good move or bad move?"},
                        ]
                        continue
                break
        except TeacherError as exc:
            info["llm_errors"] = 1
            return Verdict(
                0, text=text, source=self.name, latency_s=time.perf_counter() - t0, error=str(exc), info=info
            )
        return self._finish(text, data["choices"][0], info, t0)

    def _finish(self, text: str, choice: Any, info: dict[str, Any], t0: float) -> Verdict:
        """The verdict of one answer (``choice`` of the response): parsed text or log-probabilities, priced."""
        verdict = self.parse(text) if self.opts.verdict == "text" else self._from_logprobs(choice, text, info)
        if self.opts.constrain != "none" and text.strip().lower() not in ANSWERS:
            info["unconstrained_replies"] = 1
        info["cost_usd"] = (
            info["prompt_tokens"] / 1000 * self.opts.price_prompt_per_1k
            + info["completion_tokens"] / 1000 * self.opts.price_completion_per_1k
        )
        return Verdict(
            verdict.score,
            text=text,
            source=self.name,
            latency_s=time.perf_counter() - t0,
            error=verdict.error,
            info=info,
        )

    async def _sample_choices(self, q: Query, n: int) -> list[Verdict]:
        """``n`` answers from one request with the API's ``n``; fewer (or none) when the server
        ignores or refuses it, which is then remembered and the caller draws the rest one by one."""
        t0 = time.perf_counter()
        info: dict[str, Any] = {"prompt_tokens": 0, "completion_tokens": 0, "tool_calls": 0, "cache_hits": 0}
        body: dict[str, Any] = {
            "model": self.opts.model,
            "messages": self.messages(q),
            "temperature": self.opts.temperature,
            "max_tokens": self.opts.max_tokens,
            "n": n,
            **self.opts.extra_body,
            **self.constrain_body(),
        }
        if self.opts.verdict == "logprobs":
            body.update(logprobs=True, top_logprobs=self.opts.top_logprobs)
        try:
            data = await self._post(body, info)
            choices = [c for c in data["choices"] if isinstance(c, dict) and isinstance(c.get("message"), dict)]
        except (TeacherError, KeyError, TypeError):
            self._n_supported = False
            return []
        if len(choices) < n:
            self._n_supported = False
        out = []
        for k, choice in enumerate(choices[:n]):
            # the request's tokens are booked on its first answer
            own = info if k == 0 else {"prompt_tokens": 0, "completion_tokens": 0, "tool_calls": 0, "cache_hits": 0}
            out.append(self._finish(choice["message"].get("content") or "", choice, own, t0))
        return out

    def _from_logprobs(self, choice: Any, text: str, info: dict[str, Any]) -> Verdict:
        """``verdict: logprobs``: +-1 when P(good move) and P(bad move) differ by more than ``min_margin``."""
        logprobs = choice.get("logprobs") if isinstance(choice, dict) else None
        if not logprobs:
            return Verdict(0, error=NO_LOGPROBS)
        probs = answer_probabilities(logprobs)
        if probs is None:
            return Verdict(0, error=f"no token of the answer starts 'good' or 'bad': {text[:60]!r}")
        good, bad, position = probs
        # the model's choice between the two answers: P(good | good or bad) against P(bad | ...)
        p_good, p_bad = good / (good + bad), bad / (good + bad)
        margin = p_good - p_bad
        info.update(p_good=round(p_good, 4), p_bad=round(p_bad, 4), margin=round(margin, 4))
        info.update(answer_mass=round(good + bad, 4), logprob_position=position)
        return Verdict(1 if margin > self.opts.min_margin else -1 if margin < -self.opts.min_margin else 0)

    def _message(self, data: Any) -> dict[str, Any]:
        try:
            message = data["choices"][0]["message"]
        except (KeyError, IndexError, TypeError):
            raise TeacherError(f"{self.name}: response has no choices[0].message: {json.dumps(data)[:200]}") from None
        if not isinstance(message, dict):
            raise TeacherError(f"{self.name}: choices[0].message is not an object")
        return message

    def _run_native_call(self, call: dict[str, Any], scene: SceneState, info: dict[str, Any]) -> dict[str, Any]:
        info["tool_calls"] += 1
        fn = call.get("function") or {}
        name = fn.get("name", "")
        try:
            args = json.loads(fn.get("arguments") or "{}")
            if not isinstance(args, dict):
                raise ValueError
        except ValueError:
            result = f"error: arguments must be a JSON object; received {fn.get('arguments')!r}"
        else:
            result = self._call_tool(name, args, scene)
        return {"role": "tool", "tool_call_id": call.get("id", ""), "content": result}

    def _run_text_call(self, name: str, raw_args: str, scene: SceneState, info: dict[str, Any]) -> str:
        info["tool_calls"] += 1
        values = [a.strip().strip("'\"") for a in raw_args.split(",") if a.strip()]
        params = list(self.tools[name].parameters.get("properties", {}))
        if len(values) != len(params):
            return f"error: {name} takes {len(params)} arguments ({', '.join(params)}); received {len(values)}"
        return self._call_tool(name, dict(zip(params, values)), scene)

    def _call_tool(self, name: str, args: dict[str, Any], scene: SceneState) -> str:
        tool = self.tools.get(name)
        if tool is None:
            return f"error: unknown tool {name!r}; available tools are {sorted(self.tools)}"
        return tool.call(scene, args)

    async def _post(self, body: dict[str, Any], info: dict[str, Any]) -> Any:
        key = None
        if self.opts.cache and self.opts.temperature == 0:
            key = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
            if key in self._cache:
                info["cache_hits"] += 1
                self.counters["cache_hits"] += 1
                self._cache.move_to_end(key)
                return self._cache[key]
        if not any(b.allow() for b in self._breakers.values()):
            raise TeacherError(f"{self.name}: circuit open after repeated failures; retrying later")
        httpx = self._httpx
        last = ""
        failed: set[str] = set()
        for attempt in range(self.opts.retries + 1):
            wait = min(self.opts.max_backoff_s, self.opts.backoff_s * 2**attempt) * (0.5 + random.random() / 2)
            url = self._pick(failed)
            if url is None:
                break
            info["server"] = url
            self._outstanding[url] += 1
            try:
                self.counters["requests"] += 1
                resp = await self._client.post(f"{url}/chat/completions", json=body)
            except httpx.TimeoutException:
                last = f"timed out after {self.opts.timeout_s} s"
            except httpx.TransportError as exc:
                last = f"connection failed ({type(exc).__name__})"
            else:
                if resp.status_code == 200:
                    try:
                        data = resp.json()
                    except ValueError:
                        self._breakers[url].record(False)
                        raise TeacherError(f"{self.name}: malformed JSON from server: {resp.text[:120]!r}") from None
                    usage = data.get("usage") or {} if isinstance(data, dict) else {}
                    info["prompt_tokens"] += int(usage.get("prompt_tokens") or 0)
                    info["completion_tokens"] += int(usage.get("completion_tokens") or 0)
                    self._breakers[url].record(True)
                    if key is not None:
                        self._cache[key] = data
                        self._trim_cache()
                    return data
                last = f"HTTP {resp.status_code}: {resp.text[:120]!r}"
                if resp.status_code != 429 and resp.status_code < 500:
                    failed.add(url)
                    break
                retry_after = resp.headers.get("retry-after")
                if retry_after:
                    try:
                        wait = min(self.opts.max_backoff_s, float(retry_after))
                    except ValueError:
                        pass
            finally:
                self._outstanding[url] -= 1
            failed.add(url)
            if attempt < self.opts.retries:
                self.counters["retries"] += 1
                if self._pick(failed, fresh_only=True) is None:  # no other server to try at once: back off
                    await asyncio.sleep(wait)
        for url in failed:  # one failed query per server it failed on (single server: as before)
            self._breakers[url].record(False)
        raise TeacherError(f"{self.name}: {last}")

    def _pick(self, failed: set[str], fresh_only: bool = False) -> str | None:
        """The server for the next attempt: one whose breaker is closed and that has not failed this
        query (else, unless ``fresh_only``, one that has), with the fewest requests outstanding."""
        open_ = [u for u in self.base_urls if self._breakers[u].allow()]
        fresh = [u for u in open_ if u not in failed]
        pool = fresh or ([] if fresh_only else open_)
        return min(pool, key=lambda u: self._outstanding[u]) if pool else None


def _with_test_frames(probe: Query) -> Query:
    """``probe`` with two made-up 64 x 64 frames (the start-up check asks with images too)."""
    from dataclasses import replace

    import numpy as np

    ramp = np.linspace(0, 255, 64, dtype=np.uint8)
    a = np.stack([np.tile(ramp, (64, 1)), np.tile(ramp[:, None], (1, 64)), np.full((64, 64), 96, np.uint8)], -1)
    return replace(probe, transition=replace(probe.transition, frames=(a, a[::-1].copy())))


def make_llm_teacher(
    cls: type[LLMTeacher],
    name: str,
    default_base_url: str,
    task: TaskSpec,
    options: dict[str, Any],
    ctx: Any,
    **overrides: Any,
) -> LLMTeacher:
    """Build an :class:`LLMTeacher` (or subclass) from a source factory's arguments."""
    from lafite_core.verdicts import parse_verdict

    opts = LLMOptions.from_dict("feedback.options", {**overrides, **options})
    return cls(
        task,
        opts,
        dict(getattr(ctx, "tools", {}) or {}),
        getattr(ctx, "parse_verdict", None) or parse_verdict,
        name,
        default_base_url,
        getattr(ctx, "prompts", None),
        worked_examples(task, opts, ctx),
    )


def worked_examples(task: TaskSpec, opts: LLMOptions, ctx: Any) -> list[dict[str, str]]:
    """The examples ``opts`` asks for: from ``examples_file``, else ``examples`` drawn by the rule oracle."""
    if opts.examples_file:
        return load_examples(opts.examples_file)[: opts.examples or None]
    if not opts.examples:
        return []
    factory = (getattr(ctx, "sources", None) or {}).get("rule_oracle")
    if factory is None:
        raise ValueError(
            "feedback.options.examples: drawing examples needs the rule_oracle source, which is not registered "
            "(see lafite plugins); or give your own with examples_file"
        )
    describe = getattr(ctx, "describe", None) or describe_transition
    return draw_examples(task, opts.examples, factory(task, {}, ctx).judge, describe, getattr(ctx, "seed", 0))
