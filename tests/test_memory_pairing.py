"""Fair pairing: for one seed every non-memory tensor starts identical across memory policies."""

import torch

from ppmstereo.config import load_config
from ppmstereo.networks import build_model

TINY = "configs/model/ppmstereo_tiny.yaml"


def _weights(policy: str) -> dict:
    torch.manual_seed(3)
    cfg = load_config(TINY, [f"model.memory.policy={policy}"]).model
    return build_model(cfg).state_dict()


def test_non_memory_weights_identical_across_policies():
    reference = _weights("none")
    shared = {k: v for k, v in reference.items() if not k.startswith("memories.")}
    assert len(shared) > 50
    for policy in ("latest", "full", "xmem", "rmem", "ppm"):
        weights = _weights(policy)
        differ = [k for k, v in shared.items() if not torch.equal(weights[k], v)]
        assert not differ, (policy, differ[:5])
        assert any(k.startswith("memories.") and "to_qk" in k for k in weights)


def test_memory_init_follows_the_seed_and_leaves_the_global_stream():
    a, b = _weights("ppm"), _weights("ppm")
    assert all(torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(4)
    other = build_model(load_config(TINY, []).model).state_dict()
    assert not torch.equal(other["memories.0.to_qk.weight"], a["memories.0.to_qk.weight"])
    assert not torch.equal(a["memories.0.to_qk.weight"], a["memories.1.to_qk.weight"])  # per scale
