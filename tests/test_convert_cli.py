"""scripts/convert_checkpoint.py end to end on a test-only architecture (the real tiny preset
under foreign names), and its one-line errors; ARCHS itself is left alone."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ppmstereo.checkpoint import load_checkpoint, load_pretrained
from ppmstereo.model_loading import build_model_from_checkpoint
from ppmstereo.config import load_config
from ppmstereo.convert.api import ARCHS, Architecture, convert_checkpoint
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.mapping import MappingSpec, Rule, Unused
from ppmstereo.networks import build_model

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "model" / "ppmstereo_tiny.yaml"
SCRIPT = ROOT / "scripts" / "convert_checkpoint.py"

TOY_SPEC = MappingSpec(
    name="toy",
    rules=(Rule(r"net\.(.*)", r"\1"),),
    unused=(Unused("classifier.weight", "a classification head the toy release never applies"),),
)


def _script():
    return load_script(str(SCRIPT.relative_to(ROOT)), "convert_checkpoint_script")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """A 'released' file: the tiny model's weights renamed ``net.*`` plus an unused head, saved
    as a DDP-style ``{"state_dict": {"module.net.…": …}}``; its manifest; the arch entry."""
    root = tmp_path_factory.mktemp("toy")
    torch.manual_seed(1)
    ours = build_model(load_config(str(TINY)).model).state_dict()
    released = {f"net.{k}": v.clone() for k, v in ours.items()}
    released["classifier.weight"] = torch.zeros(3, 4)
    manifest = {
        "source": "toy release @0000000",
        "num_tensors": len(released),
        "num_elements": sum(v.numel() for v in released.values()),
        "tensors": [[k, list(v.shape), "float32"] for k, v in released.items()],
    }
    (root / "toy.json").write_text(json.dumps(manifest))
    src = root / "toy_release.pth"
    torch.save({"state_dict": {f"module.{k}": v for k, v in released.items()}, "epoch": 3}, src)
    arch = Architecture("toy", TOY_SPEC, root / "toy.json", TINY)
    return {"root": root, "src": src, "released": released, "archs": {"toy": arch}}


def test_cli_end_to_end_loads_strictly_everywhere(toy, capsys):
    out = toy["root"] / "out" / "toy.pt"
    written = _script().main(
        ["--arch", "toy", "--src", str(toy["src"]), "--out", str(out)], archs=toy["archs"]
    )
    assert written == out and out.is_file()
    assert "wrote" in capsys.readouterr().out
    payload = load_checkpoint(out)
    record = payload["converted_from"]
    assert (
        record["file"] == "toy_release.pth" and record["arch"] == "toy" and record["spec"] == "toy"
    )
    assert record["sha256"] == hashlib.sha256(toy["src"].read_bytes()).hexdigest()
    assert record["manifest"] == "toy release @0000000" and record["dropped_unused"] == [
        "classifier.weight"
    ]
    # build_model_from_checkpoint (evaluate.py checkpoint=OUT) and init_weights (train.py) load it strictly
    model, cfg = build_model_from_checkpoint(out)
    assert cfg.model == load_config(str(TINY)).model
    for name, value in model.state_dict().items():
        assert torch.equal(value, toy["released"][f"net.{name}"]), name
    fresh = build_model(load_config(str(TINY)).model)
    assert load_pretrained(fresh, out) == {"missing": [], "unexpected": [], "mismatched": []}
    assert set(ARCHS) == {"ppmstereo_official", "dynamicstereo", "ppmstereo_vda"}  # the test arch was not registered


def test_evaluator_builds_the_converted_checkpoint(toy):
    from ppmstereo.evaluation.evaluator import build_predictor

    out = convert_checkpoint("toy", toy["src"], toy["root"] / "eval.pt", archs=toy["archs"])
    cfg = load_config(
        str(ROOT / "configs" / "eval" / "synthetic.yaml"), [f"checkpoint={out}", "eval.iters=2"]
    )
    predict = build_predictor(cfg, torch.device("cpu"), out)
    left = torch.rand(2, 3, 32, 64) * 255
    assert predict(left, torch.roll(left, -2, dims=-1)).shape == (2, 1, 32, 64)


def test_wrong_file_for_the_arch(toy, tmp_path):
    bad = dict(toy["released"])
    del bad[sorted(bad)[0]]
    bad["extra.weight"] = torch.zeros(2)
    torch.save(bad, tmp_path / "other.pth")
    with pytest.raises(ConversionError) as exc:
        convert_checkpoint("toy", tmp_path / "other.pth", tmp_path / "o.pt", archs=toy["archs"])
    message = str(exc.value)
    assert "\n" not in message and "other.pth is not the released toy network" in message
    assert "1 missing [" in message and "1 unexpected [extra.weight]" in message
    assert not (tmp_path / "o.pt").exists()


def test_preset_that_does_not_fit_the_weights(toy, tmp_path):
    with pytest.raises(ConversionError) as exc:
        convert_checkpoint(
            "toy",
            toy["src"],
            tmp_path / "o.pt",
            archs=toy["archs"],
            overrides=["model.update.head_hidden=40"],
        )
    assert "\n" not in str(exc.value) and "shapes differ [" in str(exc.value)
    assert not (tmp_path / "o.pt").exists()


def test_preset_that_does_not_build(toy, tmp_path):
    with pytest.raises(
        ConversionError, match=r"model preset .*ppmstereo_tiny.yaml does not build: "
    ):
        convert_checkpoint(
            "toy",
            toy["src"],
            tmp_path / "o.pt",
            archs=toy["archs"],
            overrides=["model.hidden_dim=48"],
        )


def test_unknown_arch():
    with pytest.raises(
        ConversionError,
        match=r"unknown architecture 'nope'; known: \['dynamicstereo', 'ppmstereo_official', 'ppmstereo_vda'\]",
    ):
        convert_checkpoint("nope", "x.pth", "y.pt")


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


def test_subprocess_errors_are_one_line(tmp_path):
    done = _run(
        "--arch",
        "dynamicstereo",
        "--src",
        str(tmp_path / "nope.pth"),
        "--out",
        "o.pt",
        cwd=tmp_path,
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == f"error: released checkpoint not found: {tmp_path / 'nope.pth'}"
    torch.save({"model": {"module.a": torch.zeros(1)}}, tmp_path / "foreign.pth")
    done = _run(
        "--arch",
        "dynamicstereo",
        "--src",
        str(tmp_path / "foreign.pth"),
        "--out",
        "o.pt",
        cwd=tmp_path,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert (
        "foreign.pth is not the released dynamicstereo network (274 tensors): 274 missing [time_embed,"
        in lines[0]
    )
    assert "(274 in all)]; 1 unexpected [a]" in lines[0]


def test_the_training_setting_is_recorded_from_the_release_name_or_given(toy, tmp_path):
    """One converted file per Table 1 row: the release's file name (or --setting) says which
    (the label it gives: tests/test_checkpoint.py)."""
    named = tmp_path / "ppmstereo_dr_sf.pth"
    named.write_bytes(toy["src"].read_bytes())
    out = convert_checkpoint("toy", named, tmp_path / "a.pt", archs=toy["archs"])
    assert load_checkpoint(out)["converted_from"]["setting"] == "DR + SF"
    given = _script().main(["--arch", "toy", "--src", str(toy["src"]), "--out", str(tmp_path / "b.pt"),
                            "--setting", "sf"], archs=toy["archs"])
    assert load_checkpoint(given)["converted_from"]["setting"] == "SF"
    unknown = convert_checkpoint("toy", toy["src"], tmp_path / "c.pt", archs=toy["archs"])
    assert load_checkpoint(unknown)["converted_from"]["setting"] is None
