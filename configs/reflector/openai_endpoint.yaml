# Reflector whose diagnosis LLM is an OpenAI-compatible chat endpoint (vLLM, llama.cpp, Ollama).
#   vllm serve Qwen/Qwen2.5-7B-Instruct --port 8000
#   guides-pl evaluate ... --reflector configs/reflector/openai_endpoint.yaml
# If the endpoint is unreachable the Reflector logs it and falls back to the template backend.
# An API key, when the server needs one, is read from the environment variable named below.
class_path: guides_pl.reflector.ReflectorConfig
init_args:
  store: runs/memory/lift.sqlite
  tau: 0.7
  k: 3
  llm: openai
  llm_base_url: http://127.0.0.1:8000/v1
  llm_model: Qwen/Qwen2.5-7B-Instruct
  llm_api_key_env: null   # e.g. OPENAI_API_KEY
  llm_timeout_s: 10.0
  embedder: minilm
