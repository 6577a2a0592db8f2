# An LLM teacher asked without waiting (feedback.asynchronous, docs/teachers.md) against the
# oracle, on Lift as configs/lift_openai.yaml ships it, apart from the URL: the loopback stand-in
# server of benchmarks/text_judge.py (the text-only judge, lafite_rule_oracle.text_server) answers
# after 0.05 s (port 18451) or 0.5 s (port 18452). Start both first:
#   python -m lafite_rule_oracle.text_server --model gpt-4o-mini --latency 0.05 --port 18451 &
#   python -m lafite_rule_oracle.text_server --model gpt-4o-mini --latency 0.5 --port 18452 &
#   lafite compare benchmarks/sweeps/async_llm_lift.yaml --out benchmarks/out/async_llm_lift \
#       --results benchmarks/results/async_llm_lift --commit
# The same judge waited for (text_judge.py's llm_http arms): benchmarks/results/text_judge.md.
base: ../../configs/lift_openai.yaml
seeds: [0, 1, 2]
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  - {name: oracle, set: {feedback.source: rule_oracle}}
  - name: llm_http_async
    set:
      feedback.asynchronous: true
      feedback.sources.llm_openai.base_url: "http://127.0.0.1:18451/v1"
  - name: llm_http_0.5s_async
    set:
      feedback.asynchronous: true
      feedback.sources.llm_openai.base_url: "http://127.0.0.1:18452/v1"
parallel: 1
