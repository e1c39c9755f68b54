"""The released networks, exactly: our presets reproduce the released code's outputs.

``tests/data/{ppmstereo_official,dynamicstereo}_seed0.npz`` hold the released code's own outputs
(cocowy1/PPMStereo @69e9e5e, facebookresearch/dynamic_stereo @c5077aa; fp32, CPU) for weights
made from the tensor manifest by ``ppmstereo.convert.rule_weights`` (seed 0), on a 6-frame
64x256 clip with N = 4 iterations. Here the same weights are written as a released-format file,
converted through ``scripts/convert_checkpoint.py``, loaded with ``build_model_from_checkpoint``
and run on the stored input. A port that differs in any layer, interpolation mode, sign or
normalisation lands far outside these tolerances (the release itself varies by ~2e-6 px).
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from _converted import converted_model

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
DISP_TOL = 1e-3  # px, max abs
STAT_TOL = 1e-4  # relative


@pytest.fixture(scope="module", params=["dynamicstereo", "ppmstereo_official"])
def released_run(request, tmp_path_factory):
    """(arch, reference arrays, our model, our output) for one released network."""
    arch = request.param
    model = converted_model(arch, 0, tmp_path_factory.mktemp(arch))
    ref = dict(np.load(DATA / f"{arch}_seed0.npz"))
    left = torch.from_numpy(ref["left"]).float()[None]
    right = torch.from_numpy(ref["right"]).float()[None]
    with torch.no_grad():
        pred = model(left, right, iters=4, return_stages=True)
    return arch, ref, model, pred, (left, right)


def _max_abs(ours: torch.Tensor, ref: np.ndarray) -> float:
    assert tuple(ours.shape) == ref.shape, (tuple(ours.shape), ref.shape)
    return float(np.abs(ours.numpy() - ref).max())


def test_final_disparity_within_1e3_px(released_run):
    _, ref, _, pred, _ = released_run
    assert _max_abs(pred.disparity[0, :, 0], ref["disparity_1_4"]) < DISP_TOL
    assert np.abs(ref["disparity_1_4"]).max() > 0.1  # the reference is not trivially zero


def test_stage_outputs(released_run):
    _, ref, _, pred, _ = released_run
    assert _max_abs(pred.stages["1/16"][0, :, 0], ref["disparity_1_16"]) < DISP_TOL
    # The 1/8 stage works in the opposite sign (the release's hand-off); reproduced, not fixed.
    assert _max_abs(pred.stages["1/8"][0, :, 0], ref["disparity_1_8"]) < DISP_TOL
    if "confidence_1_4" in ref:
        assert _max_abs(pred.confidence[0, :, 0], ref["confidence_1_4"]) < DISP_TOL
    else:
        assert pred.confidence is None  # DynamicStereo has no confidence head


def _check_stats(x: torch.Tensor, ref: dict, prefix: str) -> None:
    """x: (T, C, h, w) -> channel mean / population std over (T, h, w) and the subsample."""
    mean = x.mean(dim=(0, 2, 3))
    std = x.std(dim=(0, 2, 3), correction=0)
    scale = lambda r: np.abs(r).max()  # noqa: E731 - relative to the array's magnitude
    assert np.abs(mean.numpy() - ref[f"{prefix}.channel_mean"]).max() <= STAT_TOL * scale(ref[f"{prefix}.channel_mean"])
    assert np.abs(std.numpy() - ref[f"{prefix}.channel_std"]).max() <= STAT_TOL * scale(ref[f"{prefix}.channel_std"])
    sub = x[:, :, ::8, ::16].numpy()
    assert np.abs(sub - ref[f"{prefix}.subsample"]).max() <= STAT_TOL * scale(ref[f"{prefix}.subsample"])


def test_encoder_statistics(released_run):
    arch, ref, model, _, (left, right) = released_run
    l_img, r_img = (x[0] / 255.0 * 2 - 1 for x in (left, right))
    with torch.no_grad():
        for i, img in enumerate((l_img, r_img)):
            _check_stats(model.feature_encoder(img), ref, f"fnet.{i}")
        if arch == "ppmstereo_official":
            x16, x8, x4 = model.context_encoder(l_img)
            for i, x in enumerate((x4, x8, x16)):
                _check_stats(x, ref, f"cnet.{i}")
        else:
            assert model.context_encoder is None and not any(k.startswith("cnet") for k in ref)
