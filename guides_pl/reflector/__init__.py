"""The Reflector: confidence-triggered refinement of Instructor answers from an execution log.

Imports are lazy so `import guides_pl.reflector` stays cheap (no torch, faiss or transformers).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "ConfidenceTrigger": "confidence", "action_confidence": "confidence", "confidence_from_scores": "confidence",
    "HashingEmbedder": "embed", "SentenceEncoder": "embed",
    "FallbackLLM": "llm", "LLMBackend": "llm", "LLMError": "llm", "LLMUnavailableError": "llm", "LocalLLM": "llm",
    "OpenAICompatibleLLM": "llm", "TemplateLLM": "llm", "make_llm": "llm",
    "AddReport": "memory", "ExecutionLog": "memory", "ExecutionLogError": "memory", "Record": "memory",
    "Reflector": "loop", "ReflectorConfig": "loop", "ReflectorStats": "loop", "format_examples": "loop",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"guides_pl.reflector.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'guides_pl.reflector' has no attribute {name!r}")
