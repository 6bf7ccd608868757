# Reflector with the deterministic template diagnosis (no LLM needed; works offline).
#   guides-pl evaluate ... --instructor runs/instructor --reflector configs/reflector/template.yaml
# The execution log persists across runs: each successful episode's final (condition, action)
# pairs are added, and later runs retrieve them. Inspect it with `guides-pl memory stats --store ...`.
class_path: guides_pl.reflector.ReflectorConfig
init_args:
  store: runs/memory/lift.sqlite
  tau: 0.7            # reflect when Conf(a) < tau
  k: 3                # retrieved (condition, action) examples
  max_iterations: 1
  same_task_only: true
  llm: template
  embedder: minilm    # the packaged all-MiniLM-L6-v2 (384-d), offline
