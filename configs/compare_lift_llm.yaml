# compare_lift.yaml plus an LLM teacher (an OpenAI-compatible server on loopback, e.g. llama.cpp).
base: lift_oracle.yaml
seeds: [0, 1, 2]
set: {train.total_steps: 200000, eval.episodes: 100}
arms:
  - {name: none, set: {feedback.source: none}}
  - {name: rule_oracle, set: {feedback.source: rule_oracle}}
  - name: llm_openai
    set:
      feedback.source: llm_openai
      feedback.options: {base_url: "http://127.0.0.1:8080/v1", model: judge, tools: none, constrain: grammar}
parallel: 1
