"""The paper's training losses, on normalized targets.

Choices (the paper leaves them open):

- **wrench**: smooth L1 (Huber, ``beta = 1`` normalized unit) between the wrench
  head's raw output and ``(wrench - wrench_mean) / wrench_std``, averaged over the
  batch and the six components (each component weighs the same after
  normalization; the L1 tail keeps contact spikes from dominating).
- **deformation** (tactile-map variants): smooth L1 between the predicted
  normalized deformation and ``deformation / deform_scale``, averaged over cells
  and the three channels.
- **contact** (tactile-map variants): binary cross-entropy on the contact logits,
  averaged over cells.
- **fstar**: smooth L1 on ``(fstar - fstar_mean) / fstar_std``, averaged over the
  frames of ``fstar_mask`` only (the pre-contact frames of eligible episodes);
  exactly zero, with a gradient path, when a batch has no such frame.

The total is the weighted sum of the terms present (:class:`LossWeights`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from zerotouch._checks import fraction
from zerotouch.errors import InvalidInputError
from zerotouch.nn.model import DecoderOutput, ZeroTouchDecoder

__all__ = [
    "LossWeights",
    "wrench_loss",
    "deformation_loss",
    "contact_loss",
    "fstar_loss",
    "fstar_mask",
    "decoder_losses",
]


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms in the total.

    Attributes:
        wrench, deformation, contact, fstar: multipliers (>= 0).
        beta: smooth-L1 transition point, in normalized units.
        fstar_safety: asymmetry of the F* loss (see :func:`fstar_loss`); 0.5: none.
        pooled: ``full`` only: weight of the wrench and F* terms of the pooled
            readout (the same latent and heads on the mean of the query tokens,
            ``tactile_map``'s readout; ``forward(..., pooled_readout=True)``),
            added to the total with the ``wrench`` and ``fstar`` multipliers. It
            asks the query tokens to carry the force themselves, as the dense head
            already asks them to carry the contact. 0: none. Training only: the
            model's prediction stays the wrench token's (SPEC).
    """

    wrench: float = 1.0
    deformation: float = 1.0
    contact: float = 1.0
    fstar: float = 1.0
    beta: float = 1.0
    fstar_safety: float = 0.5
    pooled: float = 0.0


def _check_shape(t: Tensor, shape: tuple[int, ...], name: str) -> None:
    if tuple(t.shape) != shape:
        raise InvalidInputError(f"{name}: expected shape {shape}, found {tuple(t.shape)}")


def wrench_loss(
    wrench_norm: Tensor, wrench: Tensor, mean: Tensor, std: Tensor, *, beta: float = 1.0
) -> Tensor:
    """Normalized wrench loss.

    Args:
        wrench_norm: (B, 6) raw wrench-head output (``DecoderOutput.wrench_norm``).
        wrench: (B, 6) measured wrench, N and N·m.
        mean, std: (6,) training-set statistics (``model.norm.wrench_mean/std``).
        beta: smooth-L1 transition point.

    Returns:
        Scalar: mean smooth L1 over batch and components.
    """
    _check_shape(wrench, tuple(wrench_norm.shape), "wrench")
    return F.smooth_l1_loss(wrench_norm, (wrench - mean) / std, beta=beta)


def deformation_loss(
    deformation_pred: Tensor, deformation: Tensor, deform_scale: Tensor, *, beta: float = 1.0
) -> Tensor:
    """Dense deformation loss in normalized units.

    Args:
        deformation_pred: (B, gh, gw, 3) predicted normalized deformation.
        deformation: (B, gh, gw, 3) measured deformation, sensor units.
        deform_scale: (3,) per-channel scale (``model.norm.deform_scale``).
        beta: smooth-L1 transition point.

    Returns:
        Scalar: mean smooth L1 over batch, cells and channels.
    """
    _check_shape(deformation, tuple(deformation_pred.shape), "deformation")
    return F.smooth_l1_loss(deformation_pred, deformation / deform_scale, beta=beta)


def contact_loss(contact_logits: Tensor, contact: Tensor) -> Tensor:
    """Binary cross-entropy of the contact map.

    Args:
        contact_logits: (B, gh, gw) raw contact logits.
        contact: (B, gh, gw) target in [0, 1] (bool or float).

    Returns:
        Scalar: mean BCE over batch and cells.
    """
    _check_shape(contact, tuple(contact_logits.shape), "contact")
    return F.binary_cross_entropy_with_logits(contact_logits, contact.to(contact_logits.dtype))


def fstar_loss(
    fstar_norm: Tensor,
    fstar: Tensor,
    mask: Tensor,
    mean: Tensor,
    std: Tensor,
    *,
    beta: float = 1.0,
    safety: float = 0.5,
) -> Tensor:
    """F* loss on the masked (pre-contact) frames only.

    Frames outside ``mask`` contribute nothing, whatever their target (NaN allowed)
    or prediction.

    ``safety`` weighs the two ways of being wrong: a frame whose prediction asks for
    less compression than its label (``F̂* > F*``, compression is negative) counts
    ``2 * safety`` times its smooth L1, one that asks for more counts
    ``2 * (1 - safety)`` times. At 0.5 this is the plain smooth L1. Above it, where
    the image cannot tell apart grasps that need different forces (the same look,
    a different hidden content), the minimiser moves from the median of their
    labels towards the ``(1 - safety)`` quantile: the force that holds a fraction
    ``safety`` of them (the pinball loss, in the L1 regime).

    Args:
        fstar_norm: (B,) raw F*-head output (``DecoderOutput.fstar_norm``).
        fstar: (B,) per-frame F* target, N (its episode's label).
        mask: (B,) bool, the frames that supervise F*.
        mean, std: (1,) training-set statistics (``model.norm.fstar_mean/std``).
        beta: smooth-L1 transition point.
        safety: in (0, 1); the weight of asking too little (see above).

    Returns:
        Scalar: mean (weighted) smooth L1 over the masked frames; 0 if none is masked.

    Raises:
        zerotouch.InvalidInputError: a mis-shaped input, or ``safety`` outside (0, 1).
    """
    fraction("safety", safety, open_interval=True)
    b = tuple(fstar_norm.shape)
    _check_shape(fstar, b, "fstar")
    _check_shape(mask, b, "fstar_mask")
    if mask.dtype != torch.bool:
        raise InvalidInputError(f"fstar_mask: expected a bool tensor, found {mask.dtype}")
    target = torch.where(mask, (fstar - mean) / std, torch.zeros_like(fstar))
    per_frame = F.smooth_l1_loss(fstar_norm, target, beta=beta, reduction="none")
    if safety != 0.5:  # F*'s std is positive: normalized and signed N errors agree in sign
        too_little = fstar_norm > target
        per_frame = per_frame * torch.where(too_little, 2.0 * safety, 2.0 * (1.0 - safety))
    per_frame = torch.where(mask, per_frame, torch.zeros_like(per_frame))
    return per_frame.sum() / mask.sum().clamp(min=1)


def fstar_mask(
    fz: Any,
    episode_index: Any,
    *,
    contact_threshold: float = 0.2,
    eligible: Any = None,
) -> Tensor:
    """The frames that supervise F*: pre-contact frames (SPEC section 3) via
    :func:`zerotouch.labels.precontact_mask`, optionally restricted to frames of
    episodes with an F* label.

    Args:
        fz: (N,) measured normal force per frame (compression negative).
        episode_index: (N,) int64 episode id per frame.
        contact_threshold: contact when ``fz <= -contact_threshold`` (N).
        eligible: optional (N,) bool per frame, e.g. ``labels.eligible`` mapped to
            frames; frames of ineligible episodes are then dropped.

    Returns:
        (N,) bool tensor for :func:`fstar_loss` / :func:`decoder_losses`.
    """
    from zerotouch.labels import precontact_mask

    mask = np.asarray(
        precontact_mask(fz, episode_index, contact_threshold=contact_threshold), dtype=bool
    )
    if eligible is not None:
        e = np.asarray(eligible)
        if e.shape != mask.shape or e.dtype != np.bool_:
            raise InvalidInputError(
                f"eligible: expected a {mask.shape} bool array, found {e.dtype} {e.shape}"
            )
        mask = mask & e
    return torch.from_numpy(mask.copy())


def decoder_losses(
    model: ZeroTouchDecoder,
    output: DecoderOutput,
    *,
    wrench: Tensor,
    deformation: Tensor | None = None,
    contact: Tensor | None = None,
    fstar: Tensor | None = None,
    fstar_mask: Tensor | None = None,
    weights: LossWeights | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """All training losses of one batch, weighted and summed.

    Dense terms are used only by the tactile-map variants (``full``,
    ``tactile_map``); other variants ignore ``deformation`` and ``contact``, so
    one training loop serves every ablation variant.

    Args:
        model: the decoder (its ``norm.*`` buffers normalize the targets).
        output: ``model(visual, gripper, gravity)``.
        wrench: (B, 6) measured wrench.
        deformation: (B, gh, gw, 3) measured deformation (sensor units); required
            by the tactile-map variants.
        contact: (B, gh, gw) contact target; required by the tactile-map variants.
        fstar: (B,) per-frame F* target; needs ``fstar_mask``. None: no F* term.
        fstar_mask: (B,) bool, frames that supervise F* (see :func:`fstar_mask`).
        weights: term weights (default all 1).

    Returns:
        ``(total, terms)``: the weighted scalar total and the unweighted terms by
        name (``"wrench"``, ``"deformation"``, ``"contact"``, ``"fstar"``, and with
        ``weights.pooled`` ``"pooled_wrench"``, ``"pooled_fstar"``; only the ones
        computed).

    Raises:
        zerotouch.InvalidInputError: a required target is missing or mis-shaped.
    """
    w = LossWeights() if weights is None else weights
    nrm = model.norm
    if fstar is not None and fstar_mask is None:
        raise InvalidInputError(
            "fstar_mask: expected the frames that supervise F* (pre-contact), found None"
        )
    terms: dict[str, Tensor] = {}

    def readout(prefix: str, wrench_norm: Tensor, fstar_norm: Tensor) -> Tensor:
        """The weighted wrench (and F*) terms of one readout, recorded in ``terms``."""
        terms[prefix + "wrench"] = wrench_loss(wrench_norm, wrench, nrm.wrench_mean, nrm.wrench_std, beta=w.beta)
        part = w.wrench * terms[prefix + "wrench"]
        if fstar is not None:
            assert fstar_mask is not None  # checked above
            terms[prefix + "fstar"] = fstar_loss(
                fstar_norm, fstar, fstar_mask, nrm.fstar_mean, nrm.fstar_std, beta=w.beta,
                safety=w.fstar_safety,
            )
            part = part + w.fstar * terms[prefix + "fstar"]
        return part

    total = readout("", output.wrench_norm, output.fstar_norm)
    if model.config.is_dense:
        if deformation is None or contact is None:
            missing = "deformation" if deformation is None else "contact"
            raise InvalidInputError(
                f"{missing}: expected a target for variant {model.config.variant!r}, found None"
            )
        assert output.deformation is not None and output.contact_logits is not None
        terms["deformation"] = deformation_loss(
            output.deformation, deformation, nrm.deform_scale, beta=w.beta
        )
        terms["contact"] = contact_loss(output.contact_logits, contact)
        total = total + w.deformation * terms["deformation"] + w.contact * terms["contact"]
    if w.pooled > 0 and model.config.variant == "full":
        if output.pooled_wrench_norm is None or output.pooled_fstar_norm is None:
            raise InvalidInputError(
                "output: expected the pooled readout for LossWeights.pooled > 0 "
                "(forward(..., pooled_readout=True)), found None"
            )
        total = total + w.pooled * readout("pooled_", output.pooled_wrench_norm, output.pooled_fstar_norm)
    return total, terms
