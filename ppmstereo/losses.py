"""Disparity sequence loss + confidence loss (paper §3.7; docs/paper_vs_code.md).

With N predictions d^1..d^N (all iterations of all scales, full resolution) and valid pixels
``V`` (given mask & finite GT & 0 < d < max_disparity), all frames pooled:

    L_d    = sum_n w_n * mean_V |d^n - d_gt|
    L_conf = sum_n w_n * mean_V |u^n - target(d^n)|
    L      = L_d + conf_weight * L_conf

Paper (default): ``w_n = gamma^(N-n)``, ``target = exp(-|d^n - d_gt| / sigma)`` detached.
Released code (``official``): ``w_n = gamma'^(N-n)`` with ``gamma' = gamma^(15/(N-1))``
(DynamicStereo's normalised decay; w = 1 when N = 1) and
``target = exp(-0.9 |d^n - d_gt| / 7) + 0.01``, not detached (the gradient reaches d^n).

``loss.conf_gamma_mode`` can give L_conf its own decay (the paper presets: the normalised decay
on L_d, read from the paper's reference to DynamicStereo, and γ^(N−n) on L_conf, as the paper
writes it).

Two more behaviours of the released training script (docs/training.md, the recipe table):
``pooling: per_frame`` divides L by the clip length T (the release divides its pooled loss by
the number of frames; ``mean``, ours, does not), and ``max_temporal_norm`` (the release: 700)
also drops every pixel whose GT over the clip has ``sqrt(sum_t d_t^2)`` at or above it, the
sum running over the T frames of that pixel (so one frame's large disparity drops the pixel in
all frames).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import torch
from torch import Tensor, nn

from ppmstereo.spec.choices import CONF_GAMMA_MODES, GAMMA_MODES, CONF_TARGETS, POOLINGS  # noqa: E402,F401  (one table of every config choice)


def valid_mask(
    disparity: Tensor, valid: Tensor, max_disparity: float, max_temporal_norm: Optional[float] = None
) -> Tensor:
    """valid (>= 0.5) & finite(d) & 0 < d < max_disparity [& sqrt(sum_t d_t^2) < max_temporal_norm].

    All (B, T, 1, H, W); the temporal norm is taken over dim 1 (the clip's frames).
    """
    finite = torch.isfinite(disparity)
    safe = torch.where(finite, disparity, torch.zeros_like(disparity))
    given = valid >= 0.5 if valid.is_floating_point() else valid.bool()
    mask = given & finite & (safe > 0) & (safe < max_disparity)
    if max_temporal_norm is not None:
        mask = mask & (safe.square().sum(dim=1, keepdim=True).sqrt() < max_temporal_norm)
    return mask


def _masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``x`` over ``mask``; 0 (still in the graph) when the mask is empty."""
    return (x * mask).sum() / mask.sum().clamp(min=1)


class SequenceLoss(nn.Module):
    """Weighted L1 over the prediction sequence plus the confidence L1.

    Args:
        gamma: decay (0.9).
        gamma_mode: ``paper`` or ``official`` (see module docstring).
        conf_weight: weight of L_conf.
        conf_target: ``paper`` or ``official``.
        conf_sigma: sigma of the paper target (5).
        max_disparity: GT at or above this is invalid (512).
        pooling: ``mean`` or ``per_frame`` (L / T, the release).
        max_temporal_norm: None, or the release's 700 (see the module docstring).
        conf_gamma_mode: the decay of L_conf's weights: ``same`` (as ``gamma_mode``: the
            release, one loop for both terms), ``paper`` (γ^(N−n), the paper's L_conf) or
            ``official``.
    """

    def __init__(
        self,
        gamma: float = 0.9,
        gamma_mode: str = "paper",
        conf_weight: float = 1.0,
        conf_target: str = "paper",
        conf_sigma: float = 5.0,
        max_disparity: float = 512.0,
        pooling: str = "mean",
        max_temporal_norm: Optional[float] = None,
        conf_gamma_mode: str = "same",
    ) -> None:
        super().__init__()
        if pooling not in POOLINGS:
            raise ValueError(f"loss.pooling must be one of {POOLINGS}, got {pooling!r}")
        if gamma_mode not in GAMMA_MODES:
            raise ValueError(f"loss.gamma_mode must be one of {GAMMA_MODES}, got {gamma_mode!r}")
        if conf_target not in CONF_TARGETS:
            raise ValueError(f"loss.conf_target must be one of {CONF_TARGETS}, got {conf_target!r}")
        if conf_gamma_mode not in CONF_GAMMA_MODES:
            raise ValueError(f"loss.conf_gamma_mode must be one of {CONF_GAMMA_MODES}, got {conf_gamma_mode!r}")
        self.gamma, self.gamma_mode = gamma, gamma_mode
        self.conf_gamma_mode = gamma_mode if conf_gamma_mode == "same" else conf_gamma_mode
        self.conf_weight, self.conf_target, self.conf_sigma = conf_weight, conf_target, conf_sigma
        self.max_disparity, self.pooling, self.max_temporal_norm = max_disparity, pooling, max_temporal_norm

    def weights(self, n: int, mode: Optional[str] = None) -> list[float]:
        """Weight of each of the ``n`` predictions, first to last (the last weighs 1), under decay
        ``mode`` (default ``gamma_mode``)."""
        gamma = self.gamma
        if (mode or self.gamma_mode) == "official":
            gamma = self.gamma ** (15.0 / (n - 1)) if n > 1 else 1.0
        return [gamma ** (n - 1 - i) for i in range(n)]

    def confidence_target(self, error: Tensor) -> Tensor:
        """Target confidence from the absolute error |d^n - d_gt|."""
        if self.conf_target == "official":
            return torch.exp(-0.9 * error / 7.0) + 0.01  # not detached, as released
        return torch.exp(-error / self.conf_sigma).detach()

    def forward(
        self,
        predictions: Sequence[Tensor],
        confidences: Sequence[Tensor],
        disparity: Tensor,
        valid: Tensor,
    ) -> tuple[Tensor, dict[str, float]]:
        """predictions / confidences: lists of (B, T, 1, H, W); disparity, valid: (B, T, 1, H, W).

        ``confidences`` may be empty (no confidence term). Returns the loss and a dict of floats
        ``loss, loss_disp, loss_conf, epe, bad_1px, bad_3px`` (metrics of the last prediction over
        valid pixels; bad rates in %).
        """
        if len(predictions) == 0:
            raise ValueError("SequenceLoss needs at least one prediction")
        if len(confidences) not in (0, len(predictions)):
            raise ValueError(f"got {len(predictions)} predictions but {len(confidences)} confidences")
        if disparity.dim() != 5 or valid.shape != disparity.shape:
            raise ValueError(
                f"disparity and valid must both be (B, T, 1, H, W), got {tuple(disparity.shape)} and {tuple(valid.shape)}"
            )
        for p in (*predictions, *confidences):
            if p.shape != disparity.shape:
                raise ValueError(f"prediction shape {tuple(p.shape)} does not match GT {tuple(disparity.shape)}")
        mask = valid_mask(disparity, valid, self.max_disparity, self.max_temporal_norm).to(predictions[0].dtype)
        gt = torch.where(mask.bool(), disparity, torch.zeros_like(disparity))  # no NaN/inf in the graph
        weights = self.weights(len(predictions))
        conf_weights = self.weights(len(predictions), self.conf_gamma_mode)
        loss_disp = predictions[0].new_zeros(())
        loss_conf = predictions[0].new_zeros(())
        for i, (w, pred) in enumerate(zip(weights, predictions)):
            err = (pred - gt).abs()
            loss_disp = loss_disp + w * _masked_mean(err, mask)
            if confidences:
                target = self.confidence_target(err)
                loss_conf = loss_conf + conf_weights[i] * _masked_mean((confidences[i] - target).abs(), mask)
        loss = loss_disp + self.conf_weight * loss_conf
        if self.pooling == "per_frame":
            loss, loss_disp, loss_conf = (x / disparity.shape[1] for x in (loss, loss_disp, loss_conf))
        with torch.no_grad():
            err = (predictions[-1] - gt).abs()
            count = mask.sum().clamp(min=1)
            # 0-dim tensors on the loss's device: reading them (a host sync on a GPU) is left to
            # the logger, once per logging step.
            metrics = {
                "loss": loss.detach(),
                "loss_disp": loss_disp.detach(),
                "loss_conf": loss_conf.detach(),
                "epe": (err * mask).sum() / count,
                "bad_1px": 100.0 * ((err > 1) * mask).sum() / count,
                "bad_3px": 100.0 * ((err > 3) * mask).sum() / count,
            }
        return loss, metrics


def build_loss(cfg: Any) -> SequenceLoss:
    """Build the loss from the ``loss`` section of a config."""
    return SequenceLoss(
        gamma=cfg.gamma,
        gamma_mode=cfg.gamma_mode,
        conf_gamma_mode=cfg.conf_gamma_mode,
        conf_weight=cfg.conf_weight,
        conf_target=cfg.conf_target,
        conf_sigma=cfg.conf_sigma,
        max_disparity=cfg.max_disparity,
        pooling=cfg.pooling,
        max_temporal_norm=cfg.max_temporal_norm,
    )


__all__ = ["CONF_TARGETS", "GAMMA_MODES", "POOLINGS", "SequenceLoss", "build_loss", "valid_mask"]
