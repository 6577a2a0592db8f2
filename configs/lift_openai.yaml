# Lift with an LLM teacher over the OpenAI Chat Completions API (OpenAI, Azure, llama.cpp, Ollama, LM Studio).
# The key comes from the OPENAI_API_KEY environment variable (or feedback.options.key_file), never from here.
# A local llama.cpp server:   python -m llama_cpp.server --model MODEL.gguf --model_alias judge --port 8080
#   lafite train configs/lift_openai.yaml --set feedback.options.base_url=http://127.0.0.1:8080/v1
task: lift
env: {num_envs: 16, workers: auto, success_reward: 100.0}
feedback:
  source: llm_openai
  weight: 1.0
  reference: since_last_verdict
  schedule: {name: every_k, k: 4}
  sources:
    llm_openai:
      model: gpt-4o-mini            # or the alias your server gives its model
      tools: native                 # native tool calls; use "text" for servers without them
      max_tool_rounds: 2
      concurrency: 16
      timeout_s: 30.0
      retries: 3
      price_prompt_per_1k: 0.00015
      price_completion_per_1k: 0.0006
  # prompts: {observer: my_observer.txt, evaluator: my_evaluator.txt}
train: {total_steps: 200000, seed: 0}
eval: {episodes: 100}
