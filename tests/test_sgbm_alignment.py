"""Fair SGBM returns its disparity at the pixel it belongs to (padding on the left, cropped there).

The other SGBM tests use one constant disparity, which a crop of the wrong side (or a pad on the
wrong side) leaves unchanged away from the border. Here the disparity grows along the row, so
a column offset of ``num_disparities`` shows up as an error of ``num_disparities * slope`` px.
"""

import numpy as np
import torch

from ppmstereo.evaluation.sgbm import SGBMBaseline

SLOPE = 1 / 8  # px of disparity per column: d(x) = 4 + x / 8, 4 .. 20 px over 128 columns
ND = 32  # search range and fair padding; a 32-column offset is a 4 px error


def _slanted_pair(h=32, w=128, seed=0):
    """A smooth random texture seen by a slanted plane: left(x) = right(x - d(x))."""
    rng = np.random.default_rng(seed)
    margin = 24
    base = torch.from_numpy(rng.uniform(0, 255, (3, h, w + margin))).float()
    base = torch.nn.functional.avg_pool2d(base[None], 3, 1, 1)[0].numpy()
    xs = np.arange(w, dtype=np.float64)
    disparity = 4.0 + SLOPE * xs
    src = np.arange(w + margin, dtype=np.float64)
    right = base[..., margin:]
    left = np.empty_like(right)
    for c in range(3):
        for y in range(h):
            left[c, y] = np.interp(xs + margin - disparity, src, base[c, y])
    to_video = lambda a: torch.from_numpy(np.ascontiguousarray(a)).float()[None]  # noqa: E731
    return to_video(left), to_video(right), torch.from_numpy(disparity).float()


def test_fair_sgbm_disparity_is_aligned_with_the_input_columns():
    """Catches cropping the right side of the padded output, or padding the right side."""
    left, right, disparity = _slanted_pair()
    fair = SGBMBaseline(num_disparities=ND, block_size=5, fair=True)(left, right)[0, 0]
    plain = SGBMBaseline(num_disparities=ND, block_size=5, fair=False)(left, right)[0, 0]
    err_fair = (fair - disparity).abs()
    assert float(err_fair[:, ND:].mean()) < 0.5  # interior (an offset by ND columns gives 4)
    assert float(err_fair[:, :ND].mean()) < 1.0  # the padded-in border columns too
    # where plain SGBM has a value, the fair one agrees with it
    both = plain > 0
    assert float(both[:, ND:].float().mean()) > 0.9
    assert float((fair - plain).abs()[both].mean()) < 0.5
