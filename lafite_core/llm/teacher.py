"""The LLM teacher every backend shares; a backend adds only its transport details.

One :class:`LLMTeacher` query is a short chat: the static prompts first (scene observer, then
motion evaluator, so that servers reuse the cached prefix), then the scene text
(:mod:`~lafite_core.llm.prompts`). The model may call tools, natively or by writing
``distance(gripper, cube)`` (:mod:`~lafite_core.llm.protocol`); the core runs them on the
transition's geometry and answers. Its final reply becomes a verdict: parsed by the ``parse_verdict``
hook, or read from the answer's log-probabilities, or voted over several samples. Requests go through
a :class:`~lafite_core.llm.client.ChatClient` (cache, breakers, retries, server choice, accounting).
All queries of a step go out concurrently; failures (timeouts, 429/5xx after retries, garbage) give a
neutral verdict with ``error`` set, never an exception."""

from __future__ import annotations

import asyncio
import os
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from lafite_core.envs.tasks import TaskSpec
from lafite_core.feedback.advice import parse_advice
from lafite_core.feedback.sources import FeedbackSource, TeacherUnavailable
from lafite_core.feedback.tools import ToolSpec
from lafite_core.feedback.verdicts import answer_probabilities, why_neutral
from lafite_core.llm.client import ChatClient, TeacherError, content_text, reply_message
from lafite_core.llm.options import LLMOptions
from lafite_core.llm.prompts import question_messages, system_prompt, with_test_frames, worked_examples
from lafite_core.llm.protocol import ANSWERS, ToolProtocol, constrain_body
from lafite_core.values import Query, Verdict

NO_LOGPROBS = (
    "the server returned no log-probabilities; verdict: logprobs needs a server that supports "
    "logprobs/top_logprobs (OpenAI, vLLM, llama.cpp), else use verdict: text"
)
_FIX = "or set feedback.check: false to train without this check"


def _fresh_info() -> dict[str, Any]:
    """A query's accounting, which the client (tokens, cache hits) and the tools (tool calls) add to."""
    return {"prompt_tokens": 0, "completion_tokens": 0, "tool_calls": 0, "cache_hits": 0}


class LLMTeacher(FeedbackSource):
    """A teacher that asks an OpenAI-compatible chat server.

    Args:
        task: the task (its prompts and objects).
        options: validated :class:`~lafite_core.llm.options.LLMOptions`.
        tools: tools the model may call, by name (``register_tools`` hook).
        parse: ``parse(text) -> Verdict`` (the ``parse_verdict`` hook).
        name: source name written to every verdict.
        default_base_url: used when neither the options nor ``OPENAI_BASE_URL`` give one.
        prompts: ``feedback.prompts``, your own observer / evaluator prompt files.
        examples: worked examples for the system prompt.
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
        parse_advice: Callable[[str], Any] | None = None,
    ) -> None:
        urls = options.base_url if isinstance(options.base_url, list) else [options.base_url or ""]
        self.base_urls = [(u or os.environ.get("OPENAI_BASE_URL") or default_base_url).rstrip("/") for u in urls]
        self.base_url = self.base_urls[0]
        self.client = ChatClient(name, options, self.base_urls)
        self.name = name
        self.task = task
        self.opts = options
        self.protocol = ToolProtocol(options.tools, tools)
        self.tools = self.protocol.tools
        self.parse = parse
        self.prompts = dict(prompts or {})
        self.examples = list(examples or [])
        self.parse_advice = parse_advice
        """Set when the run uses advice: the reply's advice goes into its verdict."""
        self.system_prompt = system_prompt(
            task,
            self.protocol.instructions(task.reach),
            self.tools,
            self.prompts,
            self.examples,
            parse_advice is not None,
        )
        self._loop = asyncio.new_event_loop()
        self._thread: threading.Thread | None = None
        """Runs ``_loop`` once :meth:`submit` was called."""
        self.wants_frames = options.images != "none"
        self._n_supported: bool | None = None
        """Whether the server honours the API's ``n`` (self-consistency in one request); None: not tried yet."""

    @property
    def counters(self) -> dict[str, int]:
        """Requests, retries and cache hits so far (saved in ``resume.pt``)."""
        return self.client.counters

    # -- what a request says ----------------------------------------------------------------
    def messages(self, query: Query) -> list[dict[str, Any]]:
        return question_messages(self.system_prompt, query, self.opts.images, self.opts.max_images)

    # transport hooks a backend may override
    def constrain_body(self) -> dict[str, Any]:
        return constrain_body(self.opts.constrain)

    def tool_schemas(self) -> list[dict[str, Any]]:
        return self.protocol.schemas()

    def _body(self, messages: list[dict[str, Any]], final: bool, n: int | None = None) -> dict[str, Any]:
        """The request: the options' sampling settings and ``extra_body``; the tools unless ``final``;
        the answer's constraint when no tool may be called; log-probabilities for ``verdict: logprobs``."""
        body: dict[str, Any] = {
            "model": self.opts.model,
            "messages": messages,
            "temperature": self.opts.temperature,
            "max_tokens": self.opts.max_tokens,
        }
        if n is not None:
            body["n"] = n
        body.update(self.opts.extra_body)
        if self.opts.tools == "native" and self.tools and not final:
            body["tools"] = self.tool_schemas()
        if final or not self.tools:
            body.update(self.constrain_body())
        if self.opts.verdict == "logprobs":
            body.update(logprobs=True, top_logprobs=self.opts.top_logprobs)
        return body

    # -- the FeedbackSource API -------------------------------------------------------------
    def judge(self, queries: list[Query]) -> list[Verdict]:
        return self._run(self._judge_all(queries))

    def submit(self, queries: list[Query]) -> Future:
        """Send ``queries`` and return at once (``feedback.asynchronous``): the future's result is their verdicts.
        The event loop then runs in a background thread: many steps' questions in flight, ``concurrency`` at a time."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop.run_forever, name="lafite-llm", daemon=True)
            self._thread.start()
        return asyncio.run_coroutine_threadsafe(self._judge_all(queries), self._loop)

    def _run(self, coro: Any) -> Any:
        """Run ``coro`` on this teacher's own event loop, also when called inside a running one (a notebook)."""
        if self._thread is not None:  # the loop runs in the background (after submit)
            return asyncio.run_coroutine_threadsafe(coro, self._loop).result()
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return self._loop.run_until_complete(coro)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(1, thread_name_prefix="lafite-llm") as pool:
            return pool.submit(self._loop.run_until_complete, coro).result()

    def close(self) -> None:
        if self.client.is_open:
            self._run(self.client.aclose())
        if self._thread is not None:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=10)
            self._thread = None
        if not self._loop.is_closed():
            self._loop.close()

    def state_dict(self) -> dict[str, Any]:
        return self.client.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.client.load_state_dict(state)

    # -- the start-up check -----------------------------------------------------------------
    def check(self, probe: Query) -> None:
        """Before training: the server answers, serves ``model`` (when it lists models), and its
        answer to ``probe`` parses as good or bad move; else :class:`TeacherUnavailable`. A teacher
        that answered and abstained by its own rule (``verdict: logprobs`` under ``min_margin``) is
        not broken: one line says what the probe got and training starts."""
        self._run(self._check(probe))

    async def _check(self, probe: Query) -> None:
        self.client.open()
        for url in self.base_urls:
            await self._check_server(url)
        if self.opts.images != "none" and not probe.transition.frames:
            probe = with_test_frames(probe)
        verdict = await self._sample_one(probe)
        where = f"{self.name} at {self.base_url} (model {self.opts.model!r})"
        if verdict.error and self.opts.images != "none" and "HTTP 4" in verdict.error:
            raise TeacherUnavailable(
                f"{where}: the server rejected a question with images ({verdict.error}); serve a vision-language "
                f'model (docs/llm.md, "Images") or set feedback.options.images: none {_FIX}'
            )
        if verdict.error:
            raise TeacherUnavailable(f"{where}: a test query failed: {verdict.error}; {_FIX}")
        if verdict.score == 0 and "margin" in verdict.info:  # answered, and abstained by its own rule
            i = verdict.info
            print(
                f"lafite: {where}: test query: abstained, P(good) {i['p_good']:.2f} vs P(bad) {i['p_bad']:.2f} "
                f"under min_margin {self.opts.min_margin:g} (the teacher answers; training starts)",
                file=sys.stderr,
            )
        elif verdict.score == 0:
            reply = (verdict.text.strip().splitlines() or [""])[0]
            raise TeacherUnavailable(
                f"{where}: the answer to a test query (a clear good move) is neither good nor bad move: "
                f"{reply[:200]!r} ({why_neutral(verdict.text)}); check the prompts, set constrain, or raise "
                f"feedback.options.max_tokens {_FIX}"
            )

    async def _check_server(self, url: str) -> None:
        """``GET /models``: the server answers, accepts the key and (when it lists models) serves ``model``."""
        where = f"{self.name} at {url} (model {self.opts.model!r})"
        try:
            status, served = await self.client.models(url)
        except TimeoutError as exc:
            raise TeacherUnavailable(
                f"{where}: {exc}; start the server, fix feedback.options.base_url {_FIX}"
            ) from None
        except ConnectionError as exc:
            raise TeacherUnavailable(
                f"{where}: no server answers ({exc}); start it, fix feedback.options.base_url {_FIX}"
            ) from None
        if status in (401, 403):
            raise TeacherUnavailable(
                f"{where}: the server refused the API key (HTTP {status}); set {self.opts.api_key_env} "
                f"or feedback.options.key_file {_FIX}"
            )
        if status == 200 and served and self.opts.model not in served:
            raise TeacherUnavailable(
                f"{where}: the server does not serve this model; it serves {served[:8]}: "
                f"set feedback.options.model {_FIX}"
            )

    # -- judging ----------------------------------------------------------------------------
    async def _judge_all(self, queries: list[Query]) -> list[Verdict]:
        self.client.open()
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
            drawn = await self._sample_choices(q, self.opts.samples)  # (it learns whether n is honoured)
        rest = self.opts.samples - len(drawn)
        drawn += await asyncio.gather(*(self._sample_one(q) for _ in range(rest)))
        return self.vote(drawn, time.perf_counter() - t0)

    async def _sample_one(self, q: Query) -> Verdict:
        """One answer to ``q``: a chat of at most ``max_tool_rounds`` tool rounds, then the verdict."""
        t0 = time.perf_counter()
        info = _fresh_info()
        chat = self.messages(q)
        text = ""
        try:
            rounds = self.opts.max_tool_rounds if self.tools else 0
            for r in range(rounds + 1):
                final = r == rounds
                data = await self.client.post(self._body(chat, final), info)
                message = reply_message(data, self.name)
                text = content_text(message)
                follow_up = None if final else self.protocol.follow_up(message, q.transition.after, info, self.parse)
                if follow_up is None:
                    break
                chat = chat + follow_up
            return self._finish(text, data["choices"][0], info, t0)
        except Exception as exc:  # a failed query, or a reply of a shape no parser foresaw: this query's 0 only
            info["llm_errors"] = 1
            why = str(exc) if isinstance(exc, TeacherError) else f"{self.name}: unreadable reply ({exc!r:.160})"
            return Verdict(0, text=text, source=self.name, latency_s=time.perf_counter() - t0, error=why, info=info)

    async def _sample_choices(self, q: Query, n: int) -> list[Verdict]:
        """``n`` answers from one request with the API's ``n``; fewer (or none) when the server ignores or
        refuses it (remembered) or the request fails (not: a timeout says nothing of ``n``); the caller
        draws the rest one by one."""
        t0 = time.perf_counter()
        info = _fresh_info()
        try:
            data = await self.client.post(self._body(self.messages(q), final=True, n=n), info)
            choices = [c for c in data["choices"] if isinstance(c, dict) and isinstance(c.get("message"), dict)]
        except (TeacherError, KeyError, TypeError) as exc:  # refused or malformed: remembered; a timeout: not
            if not isinstance(exc, TeacherError) or exc.refused:
                self._n_supported = False
            return []
        self._n_supported = self._n_supported is not False and len(choices) >= n
        out = []
        for k, choice in enumerate(choices[:n]):
            # the request's tokens are booked on its first answer
            own = info if k == 0 else _fresh_info()
            out.append(self._finish(content_text(choice["message"]), choice, own, t0))
        return out

    # -- from answers to verdicts -----------------------------------------------------------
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
            advice=self.parse_advice(text) if self.parse_advice is not None and verdict.error is None else None,
        )

    def _from_logprobs(self, choice: Any, text: str, info: dict[str, Any]) -> Verdict:
        """``verdict: logprobs``: +-1 when P(good move) and P(bad move) differ by more than ``min_margin``."""
        logprobs = choice.get("logprobs") if isinstance(choice, dict) else None
        if not logprobs:
            return Verdict(0, error=NO_LOGPROBS)
        probs = answer_probabilities(logprobs)
        if probs is None:
            return Verdict(0, error=f"no token of the answer starts 'good' or 'bad': {text[:60]!r}")
        good, bad, position = probs
        if good + bad == 0:  # every listed log-probability underflows (a server's -9999 for masked tokens)
            return Verdict(0, error=f"the answer's 'good' and 'bad' tokens both have probability 0: {text[:60]!r}")
        # the model's choice between the two answers: P(good | good or bad) against P(bad | ...)
        p_good, p_bad = good / (good + bad), bad / (good + bad)
        margin = p_good - p_bad
        info.update(p_good=round(p_good, 4), p_bad=round(p_bad, 4), margin=round(margin, 4))
        info.update(answer_mass=round(good + bad, 4), logprob_position=position)
        return Verdict(1 if margin > self.opts.min_margin else -1 if margin < -self.opts.min_margin else 0)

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
    from lafite_core.feedback.verdicts import parse_verdict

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
        _advice_parser(ctx),
    )


def _advice_parser(ctx: Any) -> Callable[[str], Any] | None:
    """The run's advice parser when it uses advice (``SourceContext.advice``), else ``None``."""
    if not getattr(ctx, "advice", False):
        return None
    return getattr(ctx, "parse_advice", None) or parse_advice
