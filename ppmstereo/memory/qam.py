"""Quality Assessment Module (QAM, paper §3.6 "Pick", Algorithm 1 lines 3-6).

Scores every (query frame t, candidate frame m) pair of a clip:

    S^c_m     = mean_{x} u_m(x)                        confidence of frame m
    sim_{t,m} = phi(q_t) . phi(k_m)                    phi(x) = AvgPool(x) / ||AvgPool(x)||_2
    R_{t,m}   = exp(-t_{t,m} / T)                      t_{t,m}: times m was picked for t so far
    S^r       = R * sim,      S = S^c + S^r

The released code's variants (``official``) are options: max-pooled channel-mean cosine
similarity (with its transposed index) and the penalty exp(-n / (sum n + T)) with counts from 1.
All functions are pure: tensors in, tensors out. :func:`build_qam` chooses the terms once, at
construction; ``none`` switches a term off (Table 4's rows).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Callable, Optional

import torch
import torch.nn.functional as F
from torch import Tensor

from ppmstereo.spec.choices import REDUNDANCIES, SIMILARITIES  # noqa: F401  (re-exported)


def confidence_score(u: Tensor) -> Tensor:
    """S^c: spatial mean of the confidence map. (B, T, 1, h, w) -> (B, T)."""
    if u.dim() != 5 or u.shape[2] != 1:
        raise ValueError(f"confidence must have shape (B, T, 1, h, w), got {tuple(u.shape)}")
    return u.float().mean(dim=(2, 3, 4))


def _pooled_size(h: int, w: int, pool: int) -> tuple[int, int]:
    # Tiny test maps can be smaller than the pooling window: keep at least one cell.
    return max(1, h // pool), max(1, w // pool)


def similarity_paper(q: Tensor, k: Tensor, pool: int = 4) -> Tensor:
    """Paper similarity sim[b, t, m] = phi(q_t) . phi(k_m).

    phi average-pools by ``pool`` and L2-normalises the whole flattened pooled map (D*h'*w').

    Args:
        q, k: (B, T, D, h, w).
    Returns:
        (B, T, T) cosine similarities in [-1, 1].
    """
    b, t, d, h, w = q.shape
    size = _pooled_size(h, w, pool)
    pq = F.adaptive_avg_pool2d(q.float().flatten(0, 1), size).reshape(b, t, -1)
    pk = F.adaptive_avg_pool2d(k.float().flatten(0, 1), size).reshape(b, t, -1)
    pq = F.normalize(pq, dim=-1, eps=1e-8)
    pk = F.normalize(pk, dim=-1, eps=1e-8)
    return torch.einsum("btf,bmf->btm", pq, pk)


def similarity_official(q: Tensor, k: Tensor, pool: int = 4) -> Tensor:
    """Released-code similarity: AdaptiveMaxPool2d to (h/pool, w/pool), channel mean, cosine.

    The released matrix is transposed relative to cos(q_t, k_m): the row used for query frame t
    holds cos(q_m, k_t) over m. That is reproduced here (it matters since q != k).

    Args:
        q, k: (B, T, D, h, w).
    Returns:
        (B, T, T) with ``out[b, t, m] = cos(desc(q_m), desc(k_t))``.
    """
    b, t, d, h, w = q.shape
    size = _pooled_size(h, w, pool)
    dq = F.adaptive_max_pool2d(q.float().flatten(0, 1), size).mean(dim=1).reshape(b, t, -1)
    dk = F.adaptive_max_pool2d(k.float().flatten(0, 1), size).mean(dim=1).reshape(b, t, -1)
    cos = torch.einsum("btf,bmf->btm", F.normalize(dq, dim=-1, eps=1e-8), F.normalize(dk, dim=-1, eps=1e-8))
    return cos.transpose(1, 2)


def redundancy_paper(counts: Tensor) -> Tensor:
    """Paper redundancy R = exp(-t_k / T). ``counts``: (B, T, T), from 0. Returns (B, T, T)."""
    frames = counts.shape[-1]
    return torch.exp(-counts.float() / frames)


def redundancy_official(counts: Tensor) -> Tensor:
    """Released-code penalty exp(-n_k / (sum_k n_k + T)), normalised per query row.

    The release keeps counts from 1; our state counts from 0, so ``n = counts + 1``.
    """
    frames = counts.shape[-1]
    n = counts.float() + 1.0
    return torch.exp(-n / (n.sum(dim=-1, keepdim=True) + frames))


#: ``memory.similarity`` / ``memory.redundancy`` -> the term's function; ``none``: the term off
SIMILARITY_FUNCTIONS = {"paper": similarity_paper, "official": similarity_official, "none": None}
REDUNDANCY_FUNCTIONS = {"paper": redundancy_paper, "official": redundancy_official, "none": None}


@dataclass(frozen=True)
class QualityAssessment:
    """The QAM score S = S^c + R * sim for every query/candidate pair, with its terms fixed.

    Switched-off factors (None) are dropped: with similarity off S^r = R, with redundancy off
    S^r = sim, with both off S^r = 0 (the confidence-only row of Table 4).

    Attributes:
        similarity: ``(q, k) -> (B, T, T)`` or None; redundancy: ``counts -> (B, T, T)`` or None.
        use_confidence: add S^c, the candidate frame's mean confidence.
    """

    similarity: Optional[Callable[[Tensor, Tensor], Tensor]]
    redundancy: Optional[Callable[[Tensor], Tensor]]
    use_confidence: bool = True

    def __call__(self, q: Tensor, k: Tensor, confidence: Optional[Tensor], counts: Tensor) -> Tensor:
        """q, k: (B, T, D, h, w); confidence: (B, T, 1, h, w) in (0, 1) (needed with
        ``use_confidence``); counts: (B, T, T) selections of earlier iterations.
        Returns (B, T, T) float32 scores ``S[b, t, m]`` for query t and candidate m."""
        b, t = q.shape[:2]
        if counts.shape != (b, t, t):
            raise ValueError(f"counts must have shape {(b, t, t)}, got {tuple(counts.shape)}")
        score = torch.zeros(b, t, t, device=q.device)
        if self.similarity is not None or self.redundancy is not None:
            relevance = torch.ones_like(score)
            if self.similarity is not None:
                relevance = relevance * self.similarity(q, k)
            if self.redundancy is not None:
                relevance = relevance * self.redundancy(counts)
            score = score + relevance
        if self.use_confidence:
            if confidence is None:
                raise ValueError("use_confidence needs the confidence map u, got None")
            score = score + confidence_score(confidence)[:, None, :]  # S^c of the candidate frame
        return score


def build_qam(similarity: str = "paper", redundancy: str = "paper", use_confidence: bool = True,
              pool: int = 4) -> QualityAssessment:
    """The QAM with its terms chosen by name (``memory.similarity``, ``memory.redundancy``:
    ``paper`` | ``official`` | ``none``); ``pool`` is the similarity descriptor's pooling factor."""
    for key, value, table in (("similarity", similarity, SIMILARITY_FUNCTIONS),
                              ("redundancy", redundancy, REDUNDANCY_FUNCTIONS)):
        if value not in table:
            raise ValueError(f"memory.{key} must be one of {', '.join(table)}; got {value!r}")
    sim = SIMILARITY_FUNCTIONS[similarity]
    return QualityAssessment(
        similarity=None if sim is None else partial(sim, pool=pool),
        redundancy=REDUNDANCY_FUNCTIONS[redundancy],
        use_confidence=use_confidence,
    )


def official_softmax_scale(dim: int) -> float:
    """The released constant softmax scale c^-1/2 * log_12000(2c) (≈0.0522 for c = 128)."""
    return dim ** -0.5 * math.log(2 * dim) / math.log(12000)
