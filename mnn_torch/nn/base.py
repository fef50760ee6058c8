"""What the two networks (:class:`~mnn_torch.nn.model.MNN` and
:class:`~mnn_torch.nn.model.StaticMLP`) share: the input/output normalisation
stored with the model (buffers ``in_mean``, ``in_std``, ``out_mean``,
``out_std``; ``forward`` takes and returns raw units), the size check of their
constructors and the uniform draw of their parameters.
"""

from __future__ import annotations

import operator
from typing import Any, Dict, List, Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

__all__ = ["Normalized", "State", "check_sizes", "uniform_"]

#: A network's recurrent state: a flat tuple of tensors (empty for a static map).
State = Tuple[Tensor, ...]


def uniform_(param: Tensor, bound: float, generator: Optional[torch.Generator]) -> None:
    """Fill ``param`` with U[-bound, bound] draws from ``generator`` (or the global RNG)."""
    device = generator.device if generator is not None else param.device
    values = torch.empty(param.shape, dtype=param.dtype, device=device)
    values.uniform_(-bound, bound, generator=generator)
    param.copy_(values)


def check_sizes(n_in: int, hidden: Sequence[int], n_out: int) -> List[int]:
    """[n_in, *hidden, n_out] as ints, or a ValueError naming the bad size."""
    named = [("n_in", n_in), *((f"hidden[{i}]", h) for i, h in enumerate(hidden)), ("n_out", n_out)]
    sizes = []
    for name, value in named:
        try:
            size = operator.index(value)
        except TypeError:
            size = 0
        if isinstance(value, bool) or size < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
        sizes.append(size)
    return sizes


class Normalized(nn.Module):
    """Input/output normalisation buffers shared by :class:`~mnn_torch.nn.model.MNN` and
    :class:`~mnn_torch.nn.model.StaticMLP`."""

    def __init__(self, n_in: int, n_out: int) -> None:
        super().__init__()
        self.register_buffer("in_mean", torch.zeros(n_in))
        self.register_buffer("in_std", torch.ones(n_in))
        self.register_buffer("out_mean", torch.zeros(n_out))
        self.register_buffer("out_std", torch.ones(n_out))

    @classmethod
    def from_config(cls, d: Dict[str, Any]):
        """Inverse of ``config()`` (parameters freshly initialised; load a state_dict after)."""
        d = dict(d)
        kind = d.pop("kind", cls.kind)
        if kind != cls.kind:
            raise ValueError(f"config is for kind {kind!r}, not {cls.kind!r}")
        return cls(**d)

    @torch.no_grad()
    def set_normalization(self, in_mean, in_std, out_mean, out_std) -> None:
        """Store the data normalisation used by ``forward`` and ``step``.

        The net sees ``x = (u - in_mean) / in_std`` and returns
        ``y = out_mean + out_std * V^N``. Args: array-likes of shape (n_in,),
        (n_in,), (n_out,), (n_out,) (or scalars); the stds must be > 0.
        """
        for name, value in [
            ("in_mean", in_mean),
            ("in_std", in_std),
            ("out_mean", out_mean),
            ("out_std", out_std),
        ]:
            buffer = getattr(self, name)
            tensor = torch.as_tensor(value, dtype=buffer.dtype, device=buffer.device)
            if tensor.dim() > 1 or (tensor.dim() == 1 and tensor.shape != buffer.shape):
                raise ValueError(f"{name} must have shape {tuple(buffer.shape)}, got {tuple(tensor.shape)}")
            if not torch.isfinite(tensor).all():
                raise ValueError(f"{name} must be finite")
            if name.endswith("std") and not (tensor > 0).all():
                raise ValueError(f"{name} must be > 0 everywhere, got {tensor.tolist()}")
            buffer.copy_(tensor)

    def _normalize(self, u: Tensor) -> Tensor:
        return (u - self.in_mean) / self.in_std

    def _denormalize(self, v: Tensor) -> Tensor:
        return torch.addcmul(self.out_mean, self.out_std, v)

