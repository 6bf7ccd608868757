"""Conditional 1-D temporal UNet with FiLM conditioning: the denoiser of Diffusion Policy.

Architecture of Chi et al., "Diffusion Policy" (RSS 2023), CNN variant: a UNet over the action
sequence (channels = action dims, length = prediction horizon) whose residual blocks are modulated
(FiLM, per-channel scale and bias) by one global conditioning vector, the diffusion-step embedding
concatenated with the flattened observation latent. diffusers' `UNet1DModel` takes no such
conditioning, hence this module; the sinusoidal step embedding is diffusers' `Timesteps`.

:meth:`ConditionalUnet1D.add_guidance_film` gives every residual block a second FiLM input, the
guidance vector g itself (GUIDES' `inject_at="film"`): its own Mish → Linear, zero-initialised,
added to the block's FiLM output. That is the same as concatenating g to the global conditioning
with zero weights on the new columns, but leaves the base parameters' names and shapes as they
were, so a base checkpoint still loads and the UNet computes exactly what it did until training
moves the new weights.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from diffusers.models.embeddings import Timesteps
from torch import Tensor, nn


class Conv1dBlock(nn.Sequential):
    """Conv1d → GroupNorm → Mish, length preserving: (B, C_in, L) → (B, C_out, L)."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int) -> None:
        super().__init__(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks with FiLM between them and a residual connection.

    FiLM (Perez et al. 2018): `h = scale(cond) * h + bias(cond)` per channel, or only the bias
    when `film_scale` is False.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        cond_dim: int,
        kernel_size: int = 5,
        n_groups: int = 8,
        film_scale: bool = True,
    ) -> None:
        super().__init__()
        self.out_channels = out_channels
        self.film_scale = film_scale
        self.conv1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.cond_encoder = nn.Sequential(
            nn.Mish(), nn.Linear(cond_dim, out_channels * 2 if film_scale else out_channels)
        )
        self.conv2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.residual = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    @property
    def film_dim(self) -> int:
        """Width of the FiLM output (scale and bias, or bias only)."""
        return self.out_channels * 2 if self.film_scale else self.out_channels

    def forward(self, x: Tensor, cond: Tensor, film_extra: Tensor | None = None) -> Tensor:
        """x (B, C_in, L), cond (B, cond_dim), film_extra (B, film_dim) added to the FiLM output
        → (B, C_out, L)."""
        h = self.conv1(x)
        film = self.cond_encoder(cond)
        if film_extra is not None:
            film = film + film_extra
        film = film.unsqueeze(-1)
        if self.film_scale:
            scale, bias = film.split(self.out_channels, dim=1)
            h = scale * h + bias
        else:
            h = h + film
        return self.conv2(h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """ε-network (or x₀-network) ε_θ(a_k, k, c) over action sequences.

    Args:
        action_dim: A, channels of the input/output sequence.
        global_cond_dim: width of the conditioning vector c (T_o · D for Diffusion Policy).
        down_dims: channels per UNet level; the sequence is halved between levels, so the
            horizon must be divisible by 2 ** (len(down_dims) - 1).
        kernel_size: temporal kernel of every conv (5 in the paper).
        n_groups: GroupNorm groups (8 in the paper); must divide every entry of down_dims.
        diffusion_step_embed_dim: width of the diffusion-step embedding.
        film_scale: FiLM predicts scale and bias (paper) instead of bias only.
    """

    def __init__(
        self,
        action_dim: int,
        global_cond_dim: int,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
        diffusion_step_embed_dim: int = 256,
        film_scale: bool = True,
    ) -> None:
        super().__init__()
        down_dims = tuple(int(d) for d in down_dims)
        if not down_dims:
            raise ValueError("down_dims must name at least one UNet level")
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(f"down_dims {down_dims}: {bad} not divisible by n_groups={n_groups} (GroupNorm)")
        if kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd to preserve the sequence length, got {kernel_size}")
        self.action_dim = action_dim
        self.global_cond_dim = global_cond_dim
        self.down_dims = down_dims
        self.horizon_multiple = 2 ** (len(down_dims) - 1)

        dsed = diffusion_step_embed_dim
        # cat(sin, cos) with frequencies exp(-log(1e4) i / (half - 1)), as in the paper's code.
        self.diffusion_step_encoder = nn.Sequential(
            Timesteps(dsed, flip_sin_to_cos=False, downscale_freq_shift=1),
            nn.Linear(dsed, dsed * 4),
            nn.Mish(),
            nn.Linear(dsed * 4, dsed),
        )
        cond_dim = dsed + global_cond_dim

        def block(c_in: int, c_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups, film_scale)

        in_out = list(zip((action_dim, *down_dims[:-1]), down_dims, strict=True))
        self.down_modules = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            last = i == len(in_out) - 1
            down = nn.Identity() if last else nn.Conv1d(c_out, c_out, 3, stride=2, padding=1)
            self.down_modules.append(nn.ModuleList([block(c_in, c_out), block(c_out, c_out), down]))

        mid = down_dims[-1]
        self.mid_modules = nn.ModuleList([block(mid, mid), block(mid, mid)])

        self.up_modules = nn.ModuleList()
        for c_out, c_in in reversed(in_out[1:]):
            # 2 * c_in: the decoder input is concatenated with the encoder's skip feature.
            up = nn.ConvTranspose1d(c_out, c_out, 4, stride=2, padding=1)
            self.up_modules.append(nn.ModuleList([block(2 * c_in, c_out), block(c_out, c_out), up]))

        self.final_conv = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], action_dim, 1),
        )
        self.guidance_film: nn.ModuleList | None = None

    def residual_blocks(self) -> list[ConditionalResidualBlock1D]:
        """Every FiLM-conditioned block, in the order `forward` runs them."""
        blocks = [b for res1, res2, _ in self.down_modules for b in (res1, res2)]
        blocks += list(self.mid_modules)
        return blocks + [b for res1, res2, _ in self.up_modules for b in (res1, res2)]

    def add_guidance_film(self, guidance_dim: int) -> None:
        """Give each residual block a zero-initialised FiLM input for g (B, guidance_dim); idempotent."""
        if self.guidance_film is not None:
            if self.guidance_film[0][1].in_features != guidance_dim:
                raise ValueError(f"guidance FiLM already built for width {self.guidance_film[0][1].in_features}")
            return
        layers = []
        for block in self.residual_blocks():
            lin = nn.Linear(guidance_dim, block.film_dim)
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
            layers.append(nn.Sequential(nn.Mish(), lin))
        device = self.final_conv[1].weight.device
        self.guidance_film = nn.ModuleList(layers).to(device)

    def forward(self, sample: Tensor, timestep: Tensor | int, global_cond: Tensor,
                guidance: Tensor | None = None) -> Tensor:
        """Predict the noise (or clean sample) of a noisy action sequence.

        Args:
            sample: noisy actions a_k, (B, H, A).
            timestep: diffusion step k, (B,) or a scalar.
            global_cond: conditioning c, (B, global_cond_dim).
            guidance: g (B, guidance_dim) for the guidance FiLM inputs (ignored without them).

        Returns:
            (B, H, A).
        """
        if sample.dim() != 3 or sample.shape[-1] != self.action_dim:
            raise ValueError(f"sample must be (B, H, {self.action_dim}), got {tuple(sample.shape)}")
        if sample.shape[1] % self.horizon_multiple:
            raise ValueError(
                f"horizon {sample.shape[1]} must be divisible by {self.horizon_multiple} "
                f"(2 ** (len(down_dims) - 1), down_dims={self.down_dims})"
            )
        if global_cond.shape != (sample.shape[0], self.global_cond_dim):
            raise ValueError(
                f"global_cond must be ({sample.shape[0]}, {self.global_cond_dim}), got {tuple(global_cond.shape)}"
            )
        batch = sample.shape[0]
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        timestep = timestep.to(sample.device).reshape(-1).expand(batch)
        step_emb = self.diffusion_step_encoder(timestep).to(sample.dtype)
        cond = torch.cat([step_emb, global_cond], dim=-1)

        if guidance is not None and self.guidance_film is not None:
            g = guidance.to(sample.dtype)
            extra = iter([f(g) for f in self.guidance_film])
        else:
            extra = iter([None] * len(self.residual_blocks()))

        x = sample.transpose(1, 2)  # (B, A, H): channels first for Conv1d
        skips: list[Tensor] = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond, next(extra)), cond, next(extra))
            skips.append(x)
            x = down(x)
        for res in self.mid_modules:
            x = res(x, cond, next(extra))
        for res1, res2, up in self.up_modules:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(res2(res1(x, cond, next(extra)), cond, next(extra)))
        return self.final_conv(x).transpose(1, 2)
