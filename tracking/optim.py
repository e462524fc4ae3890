"""AdamW and gradient-norm clipping on a small float64 parameter vector, in numpy.

The tracker optimises one 6-vector per frame; :class:`torch.optim.AdamW` and
:func:`torch.nn.utils.clip_grad_norm_` cost more in dispatch than the arithmetic they do. These follow
torch's single-tensor CPU implementation operation for operation (decoupled weight decay, ``lerp`` for the
first moment, bias corrections from the running step count with the *current* betas, ``eps`` added after
the bias-corrected square root), so they give the same iterates to rounding; the tests hold them to torch.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AdamW", "clip_grad_norm"]


class AdamW:
    """AdamW over one parameter vector ``param`` (updated in place by :meth:`step`).

    ``lr``, ``betas`` and ``weight_decay`` may be changed between steps (the tracker's regimes do); the moments
    and the step count persist, as in a torch optimiser whose param group is edited.
    """

    def __init__(
        self,
        param: np.ndarray,
        *,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        weight_decay: float = 1e-2,
        eps: float = 1e-8,
    ):
        if param.dtype != np.float64 or param.ndim != 1:
            raise ValueError(f"param must be a float64 vector, got {param.dtype} {param.shape}")
        self.param = param
        self.lr, self.betas, self.weight_decay, self.eps = float(lr), tuple(betas), float(weight_decay), float(eps)
        self.exp_avg = np.zeros_like(param)
        self.exp_avg_sq = np.zeros_like(param)
        self.steps = 0

    def step(self, grad: np.ndarray) -> None:
        """One update of :attr:`param` with gradient ``grad``."""
        beta1, beta2 = self.betas
        self.steps += 1
        self.param *= 1.0 - self.lr * self.weight_decay
        # torch.lerp(m, g, w) = m + w (g - m) for w < 0.5, g - (g - m)(1 - w) otherwise
        w = 1.0 - beta1
        if w < 0.5:
            self.exp_avg += w * (grad - self.exp_avg)
        else:
            self.exp_avg[...] = grad - (grad - self.exp_avg) * (1.0 - w)
        self.exp_avg_sq *= beta2
        self.exp_avg_sq += (1.0 - beta2) * (grad * grad)
        bias_correction1 = 1.0 - beta1**self.steps
        bias_correction2 = 1.0 - beta2**self.steps
        denom = np.sqrt(self.exp_avg_sq) / math.sqrt(bias_correction2) + self.eps
        self.param -= (self.lr / bias_correction1) * (self.exp_avg / denom)


def clip_grad_norm(grad: np.ndarray, max_norm: float) -> float:
    """Scale ``grad`` in place to 2-norm at most ``max_norm`` (torch's ``clip_grad_norm_``: factor
    ``max_norm / (norm + 1e-6)`` where it is below 1). Returns the norm before clipping."""
    norm = float(np.sqrt(np.dot(grad, grad)))
    coef = max_norm / (norm + 1e-6)
    if coef < 1.0:
        grad *= coef
    return norm
