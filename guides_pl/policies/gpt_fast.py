"""Faster forward passes over robomimic's GPT backbone, with its parameters untouched.

Two changes, neither of which alters a parameter name or the function computed:

* attention through `F.scaled_dot_product_attention` (one fused kernel instead of matmul,
  mask, softmax, dropout, matmul); same projections, causal mask, 1/sqrt(d_h) scale, and dropout
  on the attention probabilities;
* `last_only=True`: the last block evaluates its attention query, output projection and MLP for
  the final frame only. With robomimic's default `supervise_all_steps=False` the loss reads only
  that frame, so the other T-1 outputs of the last block (and of the GMM head) are never needed.

Outputs agree with robomimic's modules to float rounding (tests compare actions with
`policy_from_checkpoint`).
"""

from __future__ import annotations

import torch.nn.functional as F
from robomimic.models.transformers import CausalSelfAttention, GPT_Backbone
from torch import Tensor, nn


class SDPACausalSelfAttention(CausalSelfAttention):
    """robomimic's `CausalSelfAttention` computed with `scaled_dot_product_attention`."""

    def forward(self, x: Tensor, last_only: bool = False) -> Tensor:
        """(B, T, D) → (B, T, D), or (B, 1, D) for the last frame when `last_only`."""
        b, t, d = x.shape
        nh = self.num_heads
        q, k, v = self.nets["qkv"](x).view(b, t, 3, nh, d // nh).permute(2, 0, 3, 1, 4)  # 3 × (B, NH, T, DH)
        p = self.attn_dropout if self.training else 0.0
        if last_only:
            # The last query may attend to every frame: the causal mask's last row is all ones.
            y = F.scaled_dot_product_attention(q[:, :, -1:], k, v, dropout_p=p)
            t = 1
        else:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=p, is_causal=True)
        y = y.transpose(1, 2).reshape(b, t, d)
        return self.nets["output_dropout"](self.nets["output"](y))


def use_sdpa(module: nn.Module) -> None:
    """Switch every robomimic `CausalSelfAttention` inside `module` to the SDPA forward
    (the instances keep their parameters and buffers)."""
    for m in module.modules():
        if type(m) is CausalSelfAttention:
            m.__class__ = SDPACausalSelfAttention


def gpt_forward(backbone: GPT_Backbone, x: Tensor, last_only: bool = False) -> Tensor:
    """`GPT_Backbone.forward`, optionally evaluating the last block for the final frame only.

    Args:
        x: input embeddings (B, T, D).
    Returns:
        (B, T, D), or (B, 1, D) when `last_only`.
    """
    blocks = list(backbone.nets["transformer"])
    if not last_only or not isinstance(blocks[-1].nets["attention"], SDPACausalSelfAttention):
        out = backbone.nets["transformer"](x)
        return backbone.nets["output_ln"](out[:, -1:] if last_only else out)
    for block in blocks[:-1]:
        x = block(x)
    last = blocks[-1].nets
    y = x[:, -1:] + last["attention"](last["ln1"](x), last_only=True)
    y = y + last["mlp"](last["ln2"](y))
    return backbone.nets["output_ln"](y)


def compile_gpt(backbone: GPT_Backbone, **compile_kwargs) -> None:
    """`torch.compile` every block of `backbone` in place (`nn.Module.compile`: parameter names and
    checkpoints are unchanged), and the sub-networks `gpt_forward(last_only=True)` calls on the last
    block. Compilation happens on the first forward (timed separately by
    benchmarks/train_throughput.py --compile)."""
    blocks = list(backbone.nets["transformer"])
    for block in blocks:
        block.compile(**compile_kwargs)
    for name in ("ln1", "ln2", "attention", "mlp"):
        blocks[-1].nets[name].compile(**compile_kwargs)
    backbone.nets["output_ln"].compile(**compile_kwargs)
