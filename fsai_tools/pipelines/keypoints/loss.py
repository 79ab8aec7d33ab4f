"""RekTNet's loss: soft-argmax location error plus optional geometric terms, per sample.

Location (the original's default ``l1_softargmax``): |dx| + |dy| summed over the keypoints,
averaged over the batch. Geometric terms (off by default, as in the original): 1 - cos between
normalised vectors that should be collinear (each side of the cone: 5-3, 3-1, 1-0 on the left,
6-4, 4-2, 2-0 on the right) and parallel (the horizontals 2-1, 4-3, 6-5). The original takes a
``tensordot`` over the batch that pairs every sample with every other; here each dot product is
within one sample.
"""

from __future__ import annotations

import torch

VERTICAL = (((5, 3), (3, 1)), ((3, 1), (1, 0)), ((6, 4), (4, 2)), ((4, 2), (2, 0)))
HORIZONTAL = (((2, 1), (4, 3)), ((4, 3), (6, 5)))


def _unit(pts: torch.Tensor, a: int, b: int) -> torch.Tensor:
    v = pts[:, b] - pts[:, a]
    u: torch.Tensor = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return u


def geo_terms(pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample (b,) vertical collinearity and horizontal parallelism losses, each in [0, 2]."""
    def term(pairs: tuple[tuple[tuple[int, int], tuple[int, int]], ...]) -> torch.Tensor:
        cos = [(_unit(pts, *p) * _unit(pts, *q)).sum(-1) for p, q in pairs]
        return torch.stack([1 - c for c in cos]).mean(0)
    return term(VERTICAL), term(HORIZONTAL)


def rektnet_loss(pred: torch.Tensor, target: torch.Tensor, gamma_vert: float = 0.0,
                 gamma_horz: float = 0.0) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of predicted (b, 7, 2) points against targets, both in [0, 1) crop units."""
    loc = (pred - target).abs().sum((1, 2)).mean()
    total = loc
    parts = {'location': float(loc.detach())}
    if gamma_vert or gamma_horz:
        v, h = geo_terms(pred)
        geo = gamma_vert * v.mean() + gamma_horz * h.mean()
        total = total + geo
        parts['geo'] = float(geo.detach())
    return total, parts
