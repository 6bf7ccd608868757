"""Diagnosis backends: the LLM that turns the Instructor's chain of thought into one question.

Step 1 of the paper's refinement loop: the LLM gets the VLM's thinking steps and the task and is
asked "what key information is still needed to proceed confidently? Output one sentence." Its
sentence is the retrieval query. Every backend implements :class:`LLMBackend`:

* :class:`LocalLLM`: a transformers causal LM, loaded by name/path, or a tiny random one built
  offline from a config (`LocalLLM.tiny()`, for tests of the plumbing).
* :class:`OpenAICompatibleLLM`: a `/v1/chat/completions` endpoint (vLLM, llama.cpp, Ollama), through
  the shared HTTP client (`guides_pl.openai_client`).
* :class:`TemplateLLM`: a deterministic template, no language model; named as such in logs.
* :class:`FallbackLLM`: wraps a primary backend and falls back (loudly) when it is unreachable.
"""

from __future__ import annotations

import logging
import os
import re
import time
from typing import Any

log = logging.getLogger(__name__)

__all__ = [
    "DIAGNOSTIC_INSTRUCTION",
    "FallbackLLM",
    "LLMBackend",
    "LLMError",
    "LLMUnavailableError",
    "LocalLLM",
    "OpenAICompatibleLLM",
    "TemplateLLM",
    "build_diagnostic_prompt",
    "make_llm",
    "one_sentence",
]

# The paper's instruction for the LLM (Reflector box, Step 1), verbatim.
DIAGNOSTIC_INSTRUCTION = (
    "Given the thinking steps and the task, what key information is still needed to proceed "
    "confidently? Output one sentence."
)


class LLMError(RuntimeError):
    """The backend answered, but not usefully (bad request, malformed response)."""


class LLMUnavailableError(LLMError):
    """The backend could not be reached (connection refused, timeout, 5xx after retries)."""


def build_diagnostic_prompt(chain_of_thought: str, task: str) -> str:
    """The Step-1 prompt: the VLM's thinking steps, the task description, the instruction."""
    return (
        f"VLM's Thinking Steps: {chain_of_thought.strip() or '(none)'}\n"
        f"Task Description: {task.strip()}\n"
        f"Instruction: {DIAGNOSTIC_INSTRUCTION}"
    )


_SENTENCE_END = re.compile(r"(?<=[.?!])\s")


def one_sentence(text: str, max_chars: int = 300) -> str:
    """The first sentence of `text` (whitespace collapsed, role prefixes and quotes removed)."""
    text = re.sub(r"<think>.*?(</think>|$)", " ", text, flags=re.S)  # reasoning models' hidden thoughts
    text = " ".join(text.replace("\r", " ").split())
    text = re.sub(r"^(assistant|answer|output|query|diagnostic query)\s*:\s*", "", text, flags=re.I)
    text = text.strip(" \"'`")
    if not text:
        return ""
    return _SENTENCE_END.split(text, maxsplit=1)[0][:max_chars].strip()


class LLMBackend:
    """Interface: `complete(prompt) -> str`; `diagnose(chain_of_thought, task) -> one sentence`."""

    name: str = "llm"

    def complete(self, prompt: str, max_new_tokens: int = 64) -> str:
        raise NotImplementedError

    def diagnose(self, chain_of_thought: str, task: str) -> str:
        """Step 1: the diagnostic query. Empty output means the backend gave nothing usable."""
        return one_sentence(self.complete(build_diagnostic_prompt(chain_of_thought, task)))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name})"


class TemplateLLM(LLMBackend):
    """Deterministic template fallback (no language model): asks for the action that fits the
    situation in the trace (its Condition, else its last step). Good enough as a retrieval query because the
    execution log is searched by (condition, action) text, and honest about what it is."""

    name = "template (deterministic fallback, no LLM)"

    def diagnose(self, chain_of_thought: str, task: str) -> str:
        # The situation: the answer's Condition when the trace has one, else its last step.
        cond = re.search(r"Condition\s*:\s*(.+?)\s*(?:\n|Next Action\s*:|$)", chain_of_thought, flags=re.I | re.S)
        steps = [s for s in re.split(r"[\n.;]+", chain_of_thought) if s.strip()]
        situation = one_sentence(cond.group(1) if cond else (steps[-1] if steps else "")).rstrip(".?! ")
        task = task.strip().rstrip(".?! ")
        if situation:
            situation = situation[0].lower() + situation[1:]
            return f"Which next action worked to {_lower_first(task)} when {situation}?"
        return f"Which next action worked at this stage of the task to {_lower_first(task)}?"

    def complete(self, prompt: str, max_new_tokens: int = 64) -> str:
        # Accept our own Step-1 prompt so the template is a drop-in `complete` backend too.
        cot = re.search(r"VLM's Thinking Steps:(.*?)\nTask Description:", prompt, flags=re.S)
        task = re.search(r"Task Description:(.*)", prompt)
        return self.diagnose(cot.group(1) if cot else "", task.group(1) if task else "")


def _lower_first(s: str) -> str:
    return s[:1].lower() + s[1:] if s else "complete the task"


class OpenAICompatibleLLM(LLMBackend):
    """A chat endpoint speaking the OpenAI `/v1/chat/completions` protocol.

    Built on the shared :class:`~guides_pl.openai_client.OpenAIChatClient` (the Instructor's too):
    retries with backoff and jitter on connection errors, timeouts, 429 and 5xx, honouring
    `Retry-After`; bounded concurrency; local servers reached without proxy; credentials only when
    configured, never logged.

    Args:
        base_url: e.g. `http://127.0.0.1:8000/v1` (vLLM), `http://127.0.0.1:11434/v1` (Ollama).
        model: the served model name.
        api_key: sent as a Bearer token only when given (or found in `api_key_env`); never logged.
        api_key_env: name of an environment variable holding the key (unset: a warning, no key).
        timeout_s: per-request timeout.
        max_retries: extra attempts on connection errors, timeouts, 429 and 5xx.
        backoff_s: first retry delay, doubled each retry (plus jitter up to `backoff_s`).
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        api_key_env: str | None = None,
        timeout_s: float = 10.0,
        max_retries: int = 2,
        backoff_s: float = 0.5,
        temperature: float = 0.0,
        system_prompt: str | None = "You are a careful assistant for a robot manipulation agent.",
    ) -> None:
        from guides_pl.openai_client import OpenAIChatClient

        if api_key_env and not api_key and not os.environ.get(api_key_env):
            # A Reflector without its LLM still works (template fallback): warn instead of failing.
            log.warning("environment variable %r (api_key_env) is not set; sending no credentials", api_key_env)
            api_key_env = None
        self.client = OpenAIChatClient(base_url, model, api_key=api_key, api_key_env=api_key_env, concurrency=1,
                                       max_retries=max_retries, timeout=timeout_s, backoff=backoff_s,
                                       temperature=temperature)
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.system_prompt = system_prompt
        self.name = f"openai-compatible({self.base_url}, model={model})"

    @property
    def url(self) -> str:
        return self.client.url

    def complete(self, prompt: str, max_new_tokens: int = 64) -> str:
        from guides_pl.openai_client import ChatError, ChatUnavailableError

        messages = [{"role": "user", "content": prompt}]
        if self.system_prompt:
            messages.insert(0, {"role": "system", "content": self.system_prompt})
        try:
            return self.client.chat(messages, max_tokens=max_new_tokens)
        except ChatUnavailableError as err:
            raise LLMUnavailableError(f"{self.name} unreachable: {err}") from None
        except ChatError as err:
            raise LLMError(f"{self.name}: {err}") from None

    def __repr__(self) -> str:  # the key stays out of reprs and logs
        return f"OpenAICompatibleLLM(base_url={self.base_url!r}, model={self.model!r}, api_key={'***' if self.client.has_api_key else None})"


class LocalLLM(LLMBackend):
    """A transformers causal LM run in-process, greedy decoding.

    Args:
        model: a model name/path for `AutoModelForCausalLM.from_pretrained`, or a loaded model.
        tokenizer: required with a loaded model; loaded from `model` otherwise.
        device: torch device string.
    """

    def __init__(self, model: Any, tokenizer: Any = None, device: str = "cpu", dtype: Any = None) -> None:
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        if isinstance(model, (str, os.PathLike)):
            self.name = f"local({os.fspath(model)})"
            tokenizer = tokenizer or AutoTokenizer.from_pretrained(model)
            model = AutoModelForCausalLM.from_pretrained(model, dtype=dtype or torch.float32)
        else:
            if tokenizer is None:
                raise ValueError("LocalLLM: a loaded model needs its tokenizer")
            self.name = f"local({type(model).__name__})"
        self.model = model.to(device).eval()
        self.tokenizer = tokenizer
        self.device = device

    @classmethod
    def tiny(cls, seed: int = 0, vocab: list[str] | None = None) -> LocalLLM:
        """A random-weight LlamaForCausalLM with a word-level tokenizer, built offline (tests)."""
        import torch
        from tokenizers import Tokenizer, decoders, models, pre_tokenizers
        from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

        words = vocab or (
            "what where which how is the a an gripper cube object robot arm grasp lift place move "
            "open close above below left right target position still needed . ?"
        ).split()
        specials = ["<unk>", "<s>", "</s>", "<pad>"]
        table = {w: i for i, w in enumerate(specials + sorted(set(words) - set(specials)))}
        tok = Tokenizer(models.WordLevel(table, unk_token="<unk>"))
        tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
        tok.decoder = decoders.WordPiece(prefix="##")  # joins word tokens with spaces
        tokenizer = PreTrainedTokenizerFast(
            tokenizer_object=tok, unk_token="<unk>", bos_token="<s>", eos_token="</s>", pad_token="<pad>"
        )
        torch.manual_seed(seed)
        config = LlamaConfig(
            vocab_size=len(table), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
            num_attention_heads=4, num_key_value_heads=2, max_position_embeddings=512,
            bos_token_id=table["<s>"], eos_token_id=table["</s>"], pad_token_id=table["<pad>"],
        )
        llm = cls(LlamaForCausalLM(config), tokenizer)
        llm.name = "local(tiny random LlamaForCausalLM)"
        return llm

    def complete(self, prompt: str, max_new_tokens: int = 64) -> str:
        import torch

        tok = self.tokenizer
        if getattr(tok, "chat_template", None):
            ids = tok.apply_chat_template(
                [{"role": "user", "content": prompt}], add_generation_prompt=True, return_tensors="pt",
                return_dict=True,
            )["input_ids"]
        else:
            ids = tok(prompt, return_tensors="pt")["input_ids"]
        ids = ids.to(self.device)
        with torch.inference_mode():
            out = self.model.generate(
                input_ids=ids, attention_mask=torch.ones_like(ids), max_new_tokens=max_new_tokens,
                do_sample=False, pad_token_id=tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id,
            )
        return tok.decode(out[0, ids.shape[1]:], skip_special_tokens=True)


class FallbackLLM(LLMBackend):
    """Use `primary`; when it is unreachable, answers unusably or returns nothing, use `fallback`
    and say so.

    After an unreachable primary it is skipped for `retry_after_s` seconds so an offline endpoint
    does not cost a timeout at every robot step; an unusable answer (a malformed body, a 4xx) is
    logged and falls back for that call only, so one bad reply does not end a rollout.
    `fallbacks` counts the diagnoses served by the fallback.
    """

    def __init__(self, primary: LLMBackend, fallback: LLMBackend | None = None, retry_after_s: float = 60.0) -> None:
        self.primary = primary
        self.fallback = fallback or TemplateLLM()
        self.retry_after_s = float(retry_after_s)
        self.name = f"{primary.name} with fallback {self.fallback.name}"
        self.fallbacks = 0
        self._down_until = 0.0

    def complete(self, prompt: str, max_new_tokens: int = 64) -> str:
        return self._call("complete", prompt, max_new_tokens)

    def diagnose(self, chain_of_thought: str, task: str) -> str:
        return self._call("diagnose", chain_of_thought, task)

    def _call(self, method: str, *args: Any) -> str:
        if time.monotonic() >= self._down_until:
            try:
                out = getattr(self.primary, method)(*args)
                if out.strip():
                    return out
                log.warning("Reflector LLM %s returned an empty answer; using %s", self.primary.name, self.fallback.name)
            except LLMUnavailableError as err:
                self._down_until = time.monotonic() + self.retry_after_s
                log.warning(
                    "Reflector LLM unreachable (%s); falling back to %s for %.0f s", err, self.fallback.name,
                    self.retry_after_s,
                )
            except LLMError as err:
                log.warning("Reflector LLM gave no usable answer (%s); using %s for this query", err,
                            self.fallback.name)
        self.fallbacks += 1
        return getattr(self.fallback, method)(*args)


def make_llm(
    kind: str = "template",
    model: str | None = None,
    base_url: str | None = None,
    api_key_env: str | None = None,
    timeout_s: float = 10.0,
    fallback: bool = True,
) -> LLMBackend:
    """Build a backend from CLI-style options: `kind` in {template, local, openai}.

    `local` needs `model` (name or path); `openai` needs `base_url` and `model`. With
    `fallback=True`, `local`/`openai` are wrapped in :class:`FallbackLLM` over the template.
    """
    if kind == "template":
        return TemplateLLM()
    if kind == "local":
        if not model:
            raise ValueError("make_llm('local') needs model= (a transformers causal LM name or path)")
        backend: LLMBackend = LocalLLM(model)
    elif kind in ("openai", "openai-compatible"):
        if not (base_url and model):
            raise ValueError("make_llm('openai') needs base_url= and model=")
        backend = OpenAICompatibleLLM(base_url, model, api_key_env=api_key_env, timeout_s=timeout_s)
    else:
        raise ValueError(f"unknown LLM backend {kind!r}; expected template, local or openai")
    return FallbackLLM(backend) if fallback else backend
