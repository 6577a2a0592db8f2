"""Queries per second against one OpenAI-compatible server: concurrency 1 vs 16, cache off vs on.

    python benchmarks/llm_batching.py --base-url http://127.0.0.1:8080/v1 [--model judge] [--queries 32]
    python benchmarks/llm_batching.py --llama-cpp      # start llama.cpp's server with SmolLM2-135M itself

Prints a table and writes benchmarks/out/llm_batching.json. A serial server (llama.cpp) gains
little from concurrency; a batching server (vLLM) should gain a lot. The cache turns repeated
questions into no request at all.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from lafite_core.envs.tasks import BUILTIN_TASKS
from lafite_core.feedback.describe import describe_transition
from lafite_core.feedback.verdicts import parse_verdict
from lafite_core.llm import LLMOptions, LLMTeacher
from lafite_core.values import Query, SceneState, Transition

LIFT = BUILTIN_TASKS["lift"]


def queries(n: int) -> list[Query]:
    out = []
    for i in range(n):
        a = SceneState(objects={"gripper": (0.0, 0.0, 1.0), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)})
        z = 1.0 - 0.002 * (i + 1) * (1 if i % 2 else -1)
        b = SceneState(objects={"gripper": (0.0, 0.0, z), "cube": (0.0, 0.0, 0.83), "goal": (0.0, 0.0, 0.9)}, step=4)
        tr = Transition(a, b)
        out.append(Query(i, 4, "lift", tr, describe_transition(LIFT, tr), "approach"))
    return out


def measure(base_url: str, model: str, concurrency: int, cache: bool, qs: list[Query], constrain: str) -> dict:
    opts = LLMOptions.from_dict(
        "bench",
        {
            "base_url": base_url,
            "model": model,
            "concurrency": concurrency,
            "cache": cache,
            "tools": "none",
            "constrain": constrain,
            "timeout_s": 120.0,
            "max_tokens": 4,
        },
    )
    t = LLMTeacher(LIFT, opts, {}, parse_verdict, "bench", base_url)
    try:
        t.judge(qs[:1])  # warm-up (also fills the cache for query 0 when on)
        t0 = time.perf_counter()
        out = t.judge(qs)
        if cache:
            out = t.judge(qs)  # the same step asked again: served from the cache
        elapsed = time.perf_counter() - t0
    finally:
        t.close()
    n = len(qs) * (2 if cache else 1)
    return {"queries": n, "seconds": elapsed, "qps": n / elapsed, "errors": sum(v.error is not None for v in out)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base-url")
    ap.add_argument("--llama-cpp", action="store_true")
    ap.add_argument("--model", default="judge")
    ap.add_argument("--queries", type=int, default=32)
    ap.add_argument("--constrain", default="none", choices=["none", "grammar", "structured_outputs"])
    ap.add_argument("--label", default="")
    ap.add_argument("--out", default="benchmarks/out/llm_batching.json")
    a = ap.parse_args()
    server = None
    if a.llama_cpp:
        from lafite_openai.local_server import INSTALL, LlamaCppServer, smollm2_gguf

        gguf = smollm2_gguf()
        if gguf is None:
            raise SystemExit(f"needs: {INSTALL}")
        server = LlamaCppServer(gguf)
        a.base_url = server.base_url
        a.label = a.label or "llama.cpp SmolLM2-135M"
    if not a.base_url:
        raise SystemExit("give --base-url or --llama-cpp")
    try:
        qs = queries(a.queries)
        res = {
            "c1_nocache": measure(a.base_url, a.model, 1, False, qs, a.constrain),
            "c16_nocache": measure(a.base_url, a.model, 16, False, qs, a.constrain),
            "c16_cache": measure(a.base_url, a.model, 16, True, qs, a.constrain),
        }
    finally:
        if server is not None:
            server.stop()
    res["concurrency_gain"] = res["c16_nocache"]["qps"] / res["c1_nocache"]["qps"]
    res["cache_gain"] = res["c16_cache"]["qps"] / res["c16_nocache"]["qps"]
    res["server"] = a.label or a.base_url
    print(f"server: {res['server']}, {a.queries} distinct queries")
    print(f"{'setting':<28}{'queries/s':>10}{'errors':>8}")
    for k in ("c1_nocache", "c16_nocache", "c16_cache"):
        print(f"{k:<28}{res[k]['qps']:>10.2f}{res[k]['errors']:>8}")
    print(f"{'concurrency 16 / 1':<28}{res['concurrency_gain']:>10.2f}x")
    print(f"{'cache on / off (repeat)':<28}{res['cache_gain']:>10.2f}x")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
