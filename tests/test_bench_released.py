"""tools/bench_released.py: argument errors and the benchmark clip (no released code involved)."""

from pathlib import Path

import pytest
import torch

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
bench = load_script("tools/bench_released.py", "bench_released")


@pytest.fixture(autouse=True)
def _no_env(monkeypatch):
    for name in ("PPMSTEREO_RELEASED_PPM", "PPMSTEREO_RELEASED_DS", "PPMSTEREO_RELEASED_SITE"):
        monkeypatch.delenv(name, raising=False)


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_missing_released_path_is_one_line(capsys):
    assert bench.main(["--networks", "dynamicstereo"]) == 2
    err = _one_line_error(capsys)
    assert "--released-ds" in err and "PPMSTEREO_RELEASED_DS" in err
    assert bench.main([]) == 2  # the PPMStereo path is checked first
    assert "--released-ppm" in _one_line_error(capsys)


def test_path_without_the_release_is_one_line(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("PPMSTEREO_RELEASED_PPM", str(tmp_path))
    assert bench.main(["--networks", "ppmstereo_official"]) == 2
    err = _one_line_error(capsys)
    assert "models/core/ppmstereo.py" in err and str(tmp_path) in err


def test_sizes_must_be_multiples_of_32():
    with pytest.raises(SystemExit):
        bench.parse_args(["--height", "100"])
    with pytest.raises(SystemExit):
        bench.parse_args(["--repeats", "0"])
    with pytest.raises(SystemExit):
        bench.parse_args(["--iters", "1"])


def test_clip_is_deterministic_uint8_and_exact_stereo():
    left, right = bench.make_clip(3, 64, 128)
    assert left.shape == right.shape == (1, 3, 3, 64, 128) and left.dtype == torch.float32
    assert torch.equal(left, left.round()) and 0 <= left.min() and left.max() <= 255 and left.std() > 20
    again = bench.make_clip(3, 64, 128)
    assert torch.equal(left, again[0]) and torch.equal(right, again[1])
    rows = slice(0, 16)  # above the square: background only, disparity 6, pan 2 px per frame
    assert torch.equal(right[0, :, :, rows, :-6], left[0, :, :, rows, 6:])
    assert torch.equal(left[0, 1, :, rows, :-2], left[0, 0, :, rows, 2:])


def test_reference_encoding_round_trips_within_the_quantum():
    from release_runner import decode_reference, encode_reference

    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 7, 11, generator=g).cumsum(-1) * 20  # smooth rows, values up to ~hundreds
    blob = encode_reference(x, 1e-4)
    y = decode_reference(blob, x.shape, 1e-4)
    assert y.shape == tuple(x.shape) and y.dtype.name == "float32"
    assert float((torch.from_numpy(y) - x).abs().max()) <= 0.5e-4 + 1e-5
    with pytest.raises(ValueError, match="int32"):
        encode_reference(torch.tensor([1e6]), 1e-4)
