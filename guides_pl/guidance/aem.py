"""ψ_η, the Auxiliary Encoding Module (paper, Methods, "Auxiliary Encoding Module").

g_t = ψ_η(T_str, I_str^t): the step instruction's embedding attends over the task description's
token embeddings (cross-attention, query = instruction, key/value = task tokens), and a small
feed-forward network maps the contextualized vector to the policy's latent width D. g_t is added
to φ's output by the policy (`decode(phi(x) + g)`), so the AEM never touches the policy itself.

The last layer is zero-initialised: at step 0 of the fine-tune g_t = 0 and the guided policy is
exactly the base policy; the zero layer still receives gradient (dL/dW = dL/dg ⊗ h), so training
moves it on the first step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

if TYPE_CHECKING:
    from guides_pl.guidance.text_encoder import TextEncoder


class AuxiliaryEncodingModule(nn.Module):
    """ψ_η: (instruction embedding, task-description embeddings) → guidance g (B, D).

    Args:
        text_dim: E, the frozen text encoder's width (384 for MiniLM).
        latent_dim: D, the policy's latent width (`policy.latent_dim`).
        d_aem: width of the attention block; sets |η| (see :func:`count_aem_parameters`).
        n_heads: attention heads (must divide `d_aem`).
        ffn_hidden: hidden width of the output FFN (default 2 * d_aem).
        use_task: False for the "no task description" ablation: the instruction alone, no attention.
        task_tokens: keys/values are the task description's token embeddings (True) or its one
            sentence embedding (False; attention over one key is then a fixed mixing of the two).
        dropout: dropout on attention weights and in the FFN.
        zero_init: zero the last layer so that g = 0 at initialisation.
    """

    def __init__(
        self,
        text_dim: int,
        latent_dim: int,
        d_aem: int = 32,
        n_heads: int = 2,
        ffn_hidden: int | None = None,
        use_task: bool = True,
        task_tokens: bool = True,
        dropout: float = 0.0,
        zero_init: bool = True,
    ) -> None:
        super().__init__()
        if d_aem % n_heads:
            raise ValueError(f"aem.d_aem={d_aem} must be divisible by aem.n_heads={n_heads}")
        self.text_dim, self.latent_dim, self.d_aem = text_dim, latent_dim, d_aem
        self.use_task, self.task_tokens = use_task, task_tokens
        hidden = ffn_hidden or 2 * d_aem
        # One projection for both texts: they share the encoder's space; the attention's own
        # q/k/v projections tell the roles apart.
        self.text_proj = nn.Linear(text_dim, d_aem)
        self.cross_attn = (
            nn.MultiheadAttention(d_aem, n_heads, dropout=dropout, batch_first=True) if use_task else None
        )
        self.norm = nn.LayerNorm(d_aem)
        self.ffn = nn.Sequential(
            nn.Linear(d_aem, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, latent_dim)
        )
        if zero_init:
            nn.init.zeros_(self.ffn[-1].weight)
            nn.init.zeros_(self.ffn[-1].bias)

    def forward(
        self, instruction: Tensor, task: Tensor | None = None, task_padding_mask: Tensor | None = None
    ) -> Tensor:
        """g_t from embeddings.

        Args:
            instruction: (B, E) sentence embeddings of the step instructions I_str^t.
            task: (B, L, E) token embeddings or (B, E) sentence embeddings of the task descriptions;
                ignored when `use_task` is False.
            task_padding_mask: (B, L) bool, True at padded task tokens.

        Returns:
            g: (B, D).
        """
        q = self.text_proj(instruction).unsqueeze(1)  # (B, 1, d)
        if self.cross_attn is not None:
            if task is None:
                raise ValueError("this AEM attends over the task description: pass `task` embeddings")
            if task.dim() == 2:
                task = task.unsqueeze(1)
            kv = self.text_proj(task)  # (B, L, d)
            ctx, _ = self.cross_attn(q, kv, kv, key_padding_mask=task_padding_mask, need_weights=False)
            q = q + ctx
        return self.ffn(self.norm(q)).squeeze(1)

    def attention_weights(self, instruction: Tensor, task: Tensor, task_padding_mask: Tensor | None = None) -> Tensor:
        """(B, L) attention of each instruction over its task tokens (averaged over heads)."""
        if self.cross_attn is None:
            raise ValueError("this AEM has no cross-attention (use_task=False)")
        q = self.text_proj(instruction).unsqueeze(1)
        kv = self.text_proj(task if task.dim() == 3 else task.unsqueeze(1))
        _, w = self.cross_attn(q, kv, kv, key_padding_mask=task_padding_mask, need_weights=True)
        return w.squeeze(1)

    def embed_texts(self, encoder: TextEncoder, tasks: Sequence[str], instructions: Sequence[str]) -> Tensor:
        """g (B, D) straight from strings, through the (cached) frozen text encoder."""
        if len(tasks) != len(instructions):
            raise ValueError(f"{len(tasks)} task descriptions for {len(instructions)} instructions")
        device = self.text_proj.weight.device
        inst = encoder.encode(instructions).to(device)
        if not self.use_task:
            return self(inst)
        if self.task_tokens:
            task, pad = encoder.encode_token_batch(tasks)
            return self(inst, task.to(device), pad.to(device))
        return self(inst, encoder.encode(tasks).to(device))

    def precompute_task(self, encoder: TextEncoder, task: str) -> None:
        """Put in `encoder`'s caches what :meth:`embed_texts` reads for `task` (its token or
        sentence embeddings; nothing without `use_task`), so a rollout's first query embeds only
        the instruction. The encoder caches by text, so the bits are those of a later call."""
        if not self.use_task:
            return
        if self.task_tokens:
            encoder.encode_tokens(task)
        else:
            encoder.encode([task])

    def num_parameters(self) -> int:
        """|η|."""
        return sum(p.numel() for p in self.parameters())


def count_aem_parameters(
    text_dim: int, latent_dim: int, d_aem: int = 32, ffn_hidden: int | None = None, use_task: bool = True
) -> int:
    """|η| of an AEM without building it (for choosing d_aem against a parameter budget)."""
    h = ffn_hidden or 2 * d_aem
    n = text_dim * d_aem + d_aem + 2 * d_aem + d_aem * h + h + h * latent_dim + latent_dim
    if use_task:
        n += 4 * d_aem * d_aem + 4 * d_aem  # in_proj (q, k, v) + out_proj, with biases
    return n


def largest_d_aem(
    text_dim: int, latent_dim: int, budget: int, n_heads: int = 2, candidates: Sequence[int] = (8, 16, 32, 48, 64, 96, 128)
) -> int | None:
    """The widest `d_aem` (a multiple of `n_heads`) whose |η| fits `budget`, or None if none does."""
    fits = [d for d in candidates if d % n_heads == 0 and count_aem_parameters(text_dim, latent_dim, d) <= budget]
    return max(fits) if fits else None


def zero_guidance(batch_size: int, latent_dim: int, device: torch.device | str = "cpu") -> Tensor:
    """g = 0 (B, D): the guided policy's output equals the base policy's."""
    return torch.zeros(batch_size, latent_dim, device=device)
