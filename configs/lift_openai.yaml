# Lift with an LLM teacher over the OpenAI Chat Completions API (OpenAI, Azure, llama.cpp, Ollama, LM Studio):
# the same settings as lift_oracle.yaml, so the two teachers are compared on identical setups.
# The key comes from the OPENAI_API_KEY environment variable (or feedback.options.key_file), never from here.
# A local llama.cpp server:   python -m llama_cpp.server --model MODEL.gguf --model_alias judge --port 8080
#   lafite train configs/lift_openai.yaml --set feedback.options.base_url=http://127.0.0.1:8080/v1 --set feedback.options.model=judge
# The text-only reference judge (what a model that follows the prompt exactly gives; README, "LLM teachers"):
#   python -m lafite_rule_oracle.text_server --task lift --model gpt-4o-mini --port 8080 --latency 0.05
task: lift
env: {num_envs: 32, workers: auto, success_reward: 100.0}
feedback:
  source: llm_openai
  weight: 1.0
  reference: since_last_verdict
  schedule: {name: every_k, k: 4}
  rules: {move: 0.02}               # the prompt and the scene text state it (as the oracle judges by it)
  sources:
    llm_openai:
      model: gpt-4o-mini            # or the alias your server gives its model
      tools: native                 # native tool calls; use "text" for servers without them
      max_tool_rounds: 2
      concurrency: 32               # all 32 envs' questions of a step at once
      timeout_s: 30.0
      retries: 3
      price_prompt_per_1k: 0.00015
      price_completion_per_1k: 0.0006
  # prompts: {observer: my_observer.txt, evaluator: my_evaluator.txt}
train:
  total_steps: 200000
  seed: 0
  rsl_rl: {num_steps_per_env: 32, save_interval: 50}
eval: {episodes: 100}
