"""QAM formulas (paper §3.6) against hand-computed values: similarity, redundancy, scores."""

import math

import pytest
import torch

from ppmstereo.memory.qam import (
    confidence_score,
    official_softmax_scale,
    build_qam,
    redundancy_official,
    redundancy_paper,
    similarity_official,
    similarity_paper,
)


def _blocks(values, block):
    """(T, D, a, b) block constants -> (1, T, D, a*block, b*block) piecewise-constant maps."""
    x = torch.tensor(values, dtype=torch.float32)
    return x.repeat_interleave(block, -1).repeat_interleave(block, -2)[None]


def test_confidence_score_is_spatial_mean():
    u = torch.zeros(1, 2, 1, 2, 2)
    u[0, 0, 0] = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    u[0, 1] = 0.6
    assert confidence_score(u)[0].tolist() == pytest.approx([0.25, 0.6])


def test_similarity_paper_hand_values():
    # D = 1, h = 2, w = 4, pool 2 -> pooled (1, 2) maps.
    q = torch.tensor([[[1.0, 3.0, 0.0, 0.0], [1.0, 3.0, 0.0, 0.0]]])  # pooled [2, 0]
    k = torch.tensor([[[0.0, 0.0, 5.0, 5.0], [1.0, 1.0, 5.0, 5.0]]])  # pooled [0.5, 5]
    qq = torch.stack([q, k], 0)[None]  # (1, T=2, 1, 2, 4): frame 1 of q = k's map
    kk = torch.stack([k, q], 0)[None]
    sim = similarity_paper(qq, kk, pool=2)
    c = (2 * 0.5) / (2 * math.sqrt(0.25 + 25))
    assert sim[0].tolist() == [pytest.approx([c, 1.0]), pytest.approx([1.0, c])]


def test_similarity_paper_normalises_whole_pooled_map():
    # Two channels: phi is L2 over the flattened (D * h' * w') map, not per channel.
    q = _blocks([[[[1.0]], [[0.0]]]], 2)  # (1, 1, 2, 2, 2): descriptor [1, 0]
    k = _blocks([[[[1.0]], [[1.0]]]], 2)  # descriptor [1, 1]
    assert similarity_paper(q, k, pool=2).item() == pytest.approx(1 / math.sqrt(2))


def test_similarity_official_maxpool_channel_mean_transposed():
    # h = w = 8, pool 4 -> 2x2 max-pooled maps, averaged over the D = 2 channels.
    q = _blocks(
        [
            [[[1, 0], [0, 0]], [[1, 0], [0, 0]]],  # desc [1, 0, 0, 0]
            [[[0, 2], [0, 0]], [[0, 0], [0, 0]]],  # desc [0, 1, 0, 0]
        ],
        4,
    )
    k = _blocks(
        [
            [[[1, 1], [0, 0]], [[1, 1], [0, 0]]],  # desc [1, 1, 0, 0]
            [[[0, 0], [0, 3]], [[0, 0], [0, 3]]],  # desc [0, 0, 0, 3]
        ],
        4,
    )
    # cos(q_i, k_j) = [[.707, 0], [.707, 0]]; the release's row t holds cos(q_m, k_t).
    s = 1 / math.sqrt(2)
    out = similarity_official(q, k, pool=4)[0]
    assert out.tolist() == [pytest.approx([s, s]), pytest.approx([0.0, 0.0], abs=1e-7)]


def test_similarity_tiny_map_smaller_than_pool():
    q = torch.randn(1, 3, 4, 2, 3)
    for fn in (similarity_paper, similarity_official):
        out = fn(q, q, pool=4)
        assert out.shape == (1, 3, 3) and torch.isfinite(out).all()


def test_redundancy_hand_values():
    counts = torch.tensor([[[0.0, 2.0], [1.0, 1.0]]])
    assert redundancy_paper(counts)[0].tolist() == [
        pytest.approx([1.0, math.exp(-1.0)]),
        pytest.approx([math.exp(-0.5), math.exp(-0.5)]),
    ]
    # Released: n = counts + 1 = [[1, 3], [2, 2]]; per-row sum 4; exp(-n / (4 + T)).
    assert redundancy_official(counts)[0].tolist() == [
        pytest.approx([math.exp(-1 / 6), math.exp(-3 / 6)]),
        pytest.approx([math.exp(-2 / 6), math.exp(-2 / 6)]),
    ]


def test_score_hand_values_and_switches():
    # Constant maps: pooled descriptors are the channel vectors.
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0]])[None, :, :, None, None].expand(1, 2, 2, 4, 4)
    k = torch.tensor([[1.0, 1.0], [1.0, 0.0]])[None, :, :, None, None].expand(1, 2, 2, 4, 4)
    sim = torch.tensor([[1 / math.sqrt(2), 1.0], [1 / math.sqrt(2), 0.0]])
    u = torch.tensor([0.2, 0.6])[None, :, None, None, None].expand(1, 2, 1, 4, 4)
    counts = torch.tensor([[[0.0, 2.0], [1.0, 0.0]]])
    red = torch.exp(-counts[0] / 2)
    conf = torch.tensor([0.2, 0.6])[None, :]  # S^c of the candidate frame m, same for every t

    def score(**kw):
        return build_qam(pool=4, **kw)(q, k, u, counts)[0]

    torch.testing.assert_close(score(), conf + red * sim)
    torch.testing.assert_close(score(similarity="none"), conf + red)
    torch.testing.assert_close(score(redundancy="none"), conf + sim)
    torch.testing.assert_close(score(similarity="none", redundancy="none"), conf.expand(2, 2))
    torch.testing.assert_close(score(use_confidence=False), red * sim)
    qam = build_qam(redundancy="none")
    assert qam.redundancy is None and qam.similarity is not None  # the terms are chosen once
    with pytest.raises(ValueError, match="confidence"):
        build_qam()(q, k, None, counts)
    with pytest.raises(ValueError, match=r"\(1, 2, 2\)"):
        build_qam()(q, k, u, torch.zeros(1, 3, 3))
    with pytest.raises(ValueError, match="memory.similarity must be one of paper, official, none"):
        build_qam(similarity="cosine")


def test_official_softmax_scale_constant():
    assert official_softmax_scale(128) == pytest.approx(0.0522, abs=1e-4)
