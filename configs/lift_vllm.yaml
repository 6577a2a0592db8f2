# Lift with an LLM teacher served by vLLM (structured outputs force "good move" / "bad move").
# Either point base_url at a running server (vllm serve MODEL --enable-prefix-caching), or let
# Lafite start one: uncomment `serve` (the server's log goes to RUN_DIR/vllm_server.log).
task: lift
env: {num_envs: 16, workers: auto, success_reward: 100.0}
feedback:
  source: llm_vllm
  weight: 1.0
  reference: since_last_verdict
  schedule: {name: every_k, k: 4}
  sources:
    llm_vllm:
      base_url: http://127.0.0.1:8000/v1
      model: lmsys/vicuna-13b-v1.5   # the paper's model; any chat model vLLM serves
      tools: text                    # "native" needs --enable-auto-tool-choice --tool-call-parser hermes
      max_tool_rounds: 1
      concurrency: 16
      # serve: {model: lmsys/vicuna-13b-v1.5, args: [--max-model-len, "4096"], startup_timeout_s: 600}
train: {total_steps: 200000, seed: 0}
eval: {episodes: 100}
