"""Running mean and variance as torch modules: observation and value normalisation.

:class:`RunningNorm` keeps the count, mean and variance of everything it was shown, merged
batch by batch with the parallel form of Welford's algorithm (Chan et al. 1979), so the
statistics do not depend on how the data was split into batches.  They are buffers: they
live in the module's ``state_dict``, hence in checkpoints and in the weights rollout workers
receive, and they are exported with the actor to ONNX.  The statistics are float64 (a long
run sees billions of observations); the normalised output has the input's dtype.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def merge_moments(
    count: Tensor, mean: Tensor, var: Tensor, b_count: Tensor, b_mean: Tensor, b_var: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Count, mean and (population) variance of two sets given each set's own."""
    total = count + b_count
    delta = b_mean - mean
    new_mean = mean + delta * (b_count / total)
    m2 = var * count + b_var * b_count + delta * delta * (count * b_count / total)
    return total, new_mean, m2 / total


class RunningNorm(nn.Module):
    """``(x - mean) / sqrt(var + eps)``, clipped to +/- ``clip``, over the last axis of size
    ``dim``; ``enabled=False`` is the identity (and ``update`` does nothing)."""

    count: Tensor  # () float64, rows seen
    mean: Tensor  # (dim,) float64
    var: Tensor  # (dim,) float64, population variance

    def __init__(
        self,
        dim: int,
        *,
        enabled: bool = True,
        clip: float = 10.0,
        eps: float = 1e-8,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.dim, self.enabled, self.clip, self.eps = dim, enabled, clip, eps
        self.register_buffer("count", torch.zeros((), dtype=torch.float64, device=device))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64, device=device))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64, device=device))

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        """Merge the rows of ``x`` (..., dim) into the statistics."""
        if not self.enabled:
            return
        rows = x.reshape(-1, self.dim).to(torch.float64)
        if rows.shape[0] == 0:
            return
        b_count = torch.tensor(float(rows.shape[0]), dtype=torch.float64, device=rows.device)
        b_mean = rows.mean(dim=0)
        b_var = rows.var(dim=0, unbiased=False)
        if self.count.item() == 0:
            self.count.copy_(b_count)
            self.mean.copy_(b_mean)
            self.var.copy_(b_var)
            return
        count, mean, var = merge_moments(self.count, self.mean, self.var, b_count, b_mean, b_var)
        self.count.copy_(count)
        self.mean.copy_(mean)
        self.var.copy_(var)

    def forward(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        mean = self.mean.to(x.dtype)
        scale = torch.rsqrt(self.var + self.eps).to(x.dtype)
        return ((x - mean) * scale).clamp(-self.clip, self.clip)

    def denormalize(self, y: Tensor) -> Tensor:
        """The inverse of ``forward`` (without its clip): values back to the data's scale."""
        if not self.enabled:
            return y
        return y * torch.sqrt(self.var + self.eps).to(y.dtype) + self.mean.to(y.dtype)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, enabled={self.enabled}, clip={self.clip}"
