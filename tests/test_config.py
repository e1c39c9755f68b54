"""Config loading: schema defaults, base includes, overrides, unknown keys."""

from pathlib import Path

import pytest

from ppmstereo.config import ConfigError, load_config

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


def test_defaults_load():
    cfg = load_config()
    assert cfg.model.memory.policy == "ppm"
    assert cfg.model.memory.k == 5
    assert cfg.train.lr == pytest.approx(3e-4)


def test_override_and_unknown_key():
    cfg = load_config(None, ["train.steps=7", "model.memory.k=3"])
    assert cfg.train.steps == 7 and cfg.model.memory.k == 3
    with pytest.raises(ConfigError, match="not_a_key"):
        load_config(None, ["train.not_a_key=1"])
    with pytest.raises(ConfigError, match="key=value"):
        load_config(None, ["train.steps"])


def test_base_include(tmp_path):
    (tmp_path / "a.yaml").write_text("train:\n  steps: 3\n  lr: 0.1\n")
    (tmp_path / "b.yaml").write_text("base: [a.yaml]\ntrain:\n  steps: 4\n")
    cfg = load_config(str(tmp_path / "b.yaml"))
    assert cfg.train.steps == 4 and cfg.train.lr == pytest.approx(0.1)


def test_include_cycle_and_missing_file(tmp_path):
    (tmp_path / "a.yaml").write_text("base: [b.yaml]\n")
    (tmp_path / "b.yaml").write_text("base: [a.yaml]\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(str(tmp_path / "a.yaml"))
    with pytest.raises(ConfigError, match="not found"):
        load_config(str(tmp_path / "missing.yaml"))


def test_unknown_key_in_file(tmp_path):
    (tmp_path / "bad.yaml").write_text("model:\n  memory:\n    kk: 3\n")
    with pytest.raises(ConfigError, match="kk"):
        load_config(str(tmp_path / "bad.yaml"))


@pytest.mark.parametrize("path", sorted(CONFIG_DIR.rglob("*.yaml")), ids=lambda p: p.name)
def test_every_config_file_loads(path):
    cfg = load_config(str(path))
    assert cfg.model.hidden_dim > 0


# ---- version 2: one key per variant term, checked once at load; older configs migrate ----------

V1 = Path(__file__).resolve().parent / "data" / "config_v1_tiny.json"


def test_choice_keys_are_checked_when_the_config_loads():
    from ppmstereo.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"model.memory.pe must be one of learned, sinusoid, none; got 'fourier'"):
        load_config(None, ["model.memory.pe=fourier"])
    with pytest.raises(ConfigError, match=r"data.test\[0\].windows must be one of first, tiled"):
        load_config("configs/eval/synthetic.yaml", ["data.test=[{name: synthetic, split: test, windows: all}]"])
    with pytest.raises(ConfigError, match="eval.tepe must be one of"):
        load_config(None, ["eval.tepe=median"])


def test_old_keys_on_the_command_line_say_what_they_became():
    from ppmstereo.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"model.memory.use_pe was renamed: set model.memory.pe=none"):
        load_config(None, ["model.memory.use_pe=false"])
    with pytest.raises(ConfigError, match=r"use_similarity was renamed: set model.memory.options.ppm.similarity=none"):
        load_config(None, ["model.memory.use_similarity=false"])
    with pytest.raises(ConfigError, match=r"return_trace was removed"):
        load_config(None, ["model.memory.return_trace=true"])


def test_a_version_1_checkpoint_config_migrates_and_its_checkpoint_loads(tmp_path):
    """The stored config of a checkpoint written before version 2 (the tiny preset with the
    redundancy term and the PE off, as the old flags said it)."""
    import json

    from ppmstereo.checkpoint import save_checkpoint
    from ppmstereo.config import CONFIG_VERSION, config_from_dict, migrate
    from ppmstereo.networks import build_model
    from ppmstereo.model_loading import build_model_from_checkpoint

    old = json.loads(V1.read_text())
    assert "version" not in old and old["model"]["memory"]["use_pe"] is False
    new = migrate(old)
    assert "use_pe" in old["model"]["memory"]  # the input is left as it was
    memory = new["model"]["memory"]
    assert new["version"] == CONFIG_VERSION and not any(k.startswith("use_") for k in memory)
    assert "return_trace" not in memory
    ppm = memory["options"]["ppm"]  # version 3 keeps PPM's own keys there
    assert (memory["pe"], ppm["redundancy"], ppm["similarity"], memory["weights"]) == ("none", "none", "paper", "sum")
    cfg = config_from_dict(old)
    assert cfg.model.memory.pe == "none" and cfg.model.encoder.sst_temporal  # keys added since: defaults
    model = build_model(cfg.model)
    assert all(m.pe is None for m in model.memories)
    path = tmp_path / "old.pt"
    save_checkpoint(path, {"config": old, "model": model.state_dict(), "step": 1})
    loaded, loaded_cfg = build_model_from_checkpoint(path)
    assert loaded_cfg.version == CONFIG_VERSION and loaded_cfg.model.memory.options.ppm.redundancy == "none"
    with pytest.raises(Exception, match="newer"):
        migrate({**old, "version": CONFIG_VERSION + 1})


def test_every_choice_key_exists_with_an_allowed_default():
    from ppmstereo.spec.choices import CHOICES, HANDOFFS, _values
    from ppmstereo.config import load_config
    from ppmstereo.model import HANDOFF_SIGNS

    cfg = load_config("configs/eval/synthetic.yaml")
    for key, allowed in CHOICES.items():
        found = list(_values(cfg, key))
        assert found or "[]" in key, f"{key} is not a config key"
        assert all(value in allowed for _, value in found), key
    assert tuple(HANDOFF_SIGNS) == HANDOFFS
