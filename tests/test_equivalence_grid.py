"""The released networks at every input size a user meets, not only at 64x256.

``tests/data/equivalence_grid/<arch>__<case>.npz`` hold the released code's outputs (cocowy1/PPMStereo
@69e9e5e, facebookresearch/dynamic_stereo @c5077aa; fp32, CPU) for the equivalence rule's weights of
seed 1 over a grid of clip lengths, heights, widths and iteration counts, written by
``tools/make_equivalence_grid.py`` (which says how). The grid's widths 288, 320 and 960 make a level
of the 1/8 or 1/16 correlation pyramid odd, where pooling other than the release's floor moves the
output by up to several px; T = 1, 2, 5, 7 resize the 5-row time embedding; N = 3 and 5 are odd.
The inputs are regenerated from their seed and checked against the stored SHA-256.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from _converted import converted_model
from release_runner import clip_sha256, load_reference, make_clip, reference_outputs
from ppmstereo.correlation import Correlation1D

GRID = Path(__file__).resolve().parent / "data" / "equivalence_grid"
TOL = 1e-3  # px (disparities) and absolute (confidence), max abs
ARCHS = ("dynamicstereo", "ppmstereo_official")
COMMON = ("t5_h96_w288_n3", "t7_h64_w320_n5", "t1_h96_w256_n3")
CASES = {"dynamicstereo": COMMON + ("t2_h544_w960_n2",), "ppmstereo_official": COMMON + ("t2_h224_w960_n2",)}
WEIGHT_SEED = 1


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    """arch -> our model with the rule weights of WEIGHT_SEED, converted once per module."""
    cache = {}

    def get(arch: str):
        if arch not in cache:
            cache.clear()  # one network in memory at a time (the tests run grouped by network)
            cache[arch] = converted_model(arch, WEIGHT_SEED, tmp_path_factory.mktemp(arch))
        return cache[arch]

    return get


def _case(arch: str, case: str):
    meta, ref = load_reference(GRID / f"{arch}__{case}.npz")
    assert (meta["arch"], meta["name"], meta["weight_seed"]) == (arch, case, WEIGHT_SEED)
    left, right = make_clip(meta["frames"], meta["height"], meta["width"], seed=meta["clip_seed"])
    assert (clip_sha256(left), clip_sha256(right)) == (meta["left_sha256"], meta["right_sha256"]), "the input clip changed"
    return meta, ref, left, right


def _ours(model, left, right, iters):
    return {k: v.numpy() for k, v in reference_outputs(model, left, right, iters).items()}


def test_the_grid_is_complete():
    stored = sorted(p.name for p in GRID.glob("*.npz"))
    assert stored == sorted(f"{a}__{c}.npz" for a in ARCHS for c in CASES[a])
    assert sum(p.stat().st_size for p in GRID.glob("*.npz")) < 6e6  # a few MB in all


def test_ceil_pooling_would_miss_the_release(converted):
    """The grid can fail: with ceil pooling the same weights miss the release at W = 288
    (DynamicStereo, the cheaper network, suffices)."""
    arch = "dynamicstereo"
    model = converted(arch)
    meta, ref, left, right = _case(arch, "t5_h96_w288_n3")
    floor = model.correlation
    model.correlation = Correlation1D(floor.levels, floor.radius, floor.impl, pool="ceil")
    try:
        ours = _ours(model, left, right, meta["iters"])
    finally:
        model.correlation = floor
    assert float(np.abs(ours["disparity_1_4"] - ref["disparity_1_4"]).max()) > 10 * TOL


@pytest.mark.parametrize("arch,case", [(a, c) for a in ARCHS for c in CASES[a]])
def test_released_outputs_at_every_size(converted, arch, case):
    model = converted(arch)
    meta, ref, left, right = _case(arch, case)
    ours = _ours(model, left, right, meta["iters"])
    if not meta["released_finite"]:
        # The released PPMStereo divides 0 by 0 in its temporal encoding at T = 1 (positions t / (T - 1)),
        # so its output is NaN; ours guards it (position 0) and is finite. A documented deviation.
        assert (arch, meta["frames"]) == ("ppmstereo_official", 1) and not ref
        assert all(np.isfinite(v).all() for v in ours.values())
        return
    assert ref.keys() <= ours.keys() and "disparity_1_4" in ref
    for key, expected in ref.items():
        assert ours[key].shape == expected.shape, (key, ours[key].shape, expected.shape)
        diff = float(np.abs(ours[key] - expected).max())
        assert diff < TOL, f"{arch} {case} {key}: max |ours - released| = {diff:.3g}"
    assert np.abs(ref["disparity_1_4"]).max() > 0.1  # not trivially zero


def test_reference_metadata_names_the_release():
    for path in GRID.glob("*.npz"):
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
        assert meta["released_commit"] == {"dynamicstereo": "c5077aa", "ppmstereo_official": "69e9e5e"}[meta["arch"]]
        assert meta["quantum"] <= 1e-4
