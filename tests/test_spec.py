"""The torch-free floor (ppmstereo/spec/): loading every shipped config imports no torch; the
catalog holds every kind a config names and each built-in's code is where its entry says; the
options check is typed; ``imports:`` resolves, merges and imports as documented; version 3
configs migrate."""

import json
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

from ppmstereo.config import CONFIG_VERSION, ConfigError, config_from_dict, load_config, migrate
from ppmstereo.spec import catalog
from ppmstereo.spec.options import KIND_KEYS

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(str(p) for p in (ROOT / "configs").rglob("*.yaml"))


def test_loading_every_shipped_config_imports_no_torch():
    code = textwrap.dedent(f"""
        import sys, warnings
        warnings.simplefilter("error")
        from ppmstereo.config import load_config
        for path in {SHIPPED!r}:
            load_config(path)
        assert "torch" not in sys.modules, sorted(m for m in sys.modules if m.startswith("torch"))[:5]
        print("ok", len({SHIPPED!r}))
    """)
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.startswith("ok"), done.stderr[-2000:]


def test_train_status_imports_no_torch(tmp_path):
    code = ("import runpy, sys; sys.argv = ['train.py', 'run.dir=%s', '--status']; "
            "runpy.run_path('train.py', run_name='__main__'); print('torch' in sys.modules)") % (tmp_path / "runs")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    state, *_, last = done.stdout.split("\n")[0].split(), done.stdout.split()[-1]
    assert state[0] == "none" and last == "False", done.stdout


@pytest.mark.parametrize("kind", list(catalog.KINDS))
def test_every_built_in_entry_loads_what_it_names(kind):
    for entry in catalog.entries(kind):
        if not isinstance(entry.target, str) and entry.target is not None:
            continue  # a plug-in's (another test imported it)
        assert entry.summary, (kind, entry.name)
        target = entry.load()
        assert target is None or callable(target) or hasattr(target, "rules"), (kind, entry.name, target)


def test_every_kind_key_defaults_to_a_registered_name():
    cfg = load_config(None)
    for spec in KIND_KEYS:
        node = cfg
        for part in spec.node.split("."):
            node = node[part]
        assert node[spec.field] in catalog.names(spec.kind), spec
    assert cfg.model.network == "ppmstereo" and cfg.version == CONFIG_VERSION == 4


def test_a_name_registered_twice_by_other_code_is_refused(catalog_sandbox):
    catalog.register("encoder", "toy", "mymod:Toy")
    catalog.register("encoder", "toy", "mymod:Toy")  # the same code again (a module re-imported): fine
    with pytest.raises(ValueError, match=r"encoder 'toy' is registered twice: by mymod:Toy and by other:Toy"):
        catalog.register("encoder", "toy", "other:Toy")


def test_options_of_a_kind_are_checked_and_only_those_in_use_are_stored(catalog_sandbox):
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class ToyOptions:
        width: int = 8
        gain: float = 1.0

    catalog.register("encoder", "toy", "mymod:build", options=ToyOptions, summary="a toy")
    cfg = load_config(None, ["model.encoder.kind=toy", "model.encoder.options.toy.gain=2"])
    assert cfg.model.encoder.options == {"toy": {"width": 8, "gain": 2.0}}
    assert load_config(None, ["model.encoder.options.toy.width=3"]).model.encoder.options == {}  # cnn in use
    for override, match in (("model.encoder.options.toy.width=true", "width must be a int like its default 8; got True"),
                            ("model.encoder.options.toy.gain=true", "gain must be a float like its default 1.0"),
                            ("model.encoder.options.toy.depth=1", r"depth is not an option of encoder 'toy' \(its options: width, gain\)"),
                            ("model.encoder.kind=nosuch", "model.encoder.kind must be one of cnn, vda_fpn, toy; got 'nosuch'"),
                            ("model.network=nosuch", "model.network must be one of ppmstereo"),
                            ("model.context.kind=nosuch", "model.context.kind must be one of split, cnn, convnext_v2_fpn")):
        with pytest.raises(ConfigError, match=match):
            load_config(None, ["model.encoder.kind=toy", override])


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(textwrap.dedent(text))
    return path


def _plugin(path: Path, name: str) -> Path:
    """A plug-in file registering context kind ``name`` (a record of its import in the module)."""
    return _write(path, f"""
        from ppmstereo.spec.catalog import register
        register("context", {name!r}, None, summary="a plug-in's")
    """)


def test_imports_resolve_merge_in_order_without_duplicates_and_are_stored(tmp_path, monkeypatch, catalog_sandbox):
    a = _plugin(tmp_path / "lib" / "plug_spec_a.py", "plug_a")
    b = _plugin(tmp_path / "lib" / "plug_spec_b.py", "plug_b")
    c = _plugin(tmp_path / "cwd" / "plug_spec_c.py", "plug_c")
    d = _plugin(tmp_path / "cwd" / "plug_spec_d.py", "plug_d")
    base = _write(tmp_path / "cfg" / "base.yaml", "imports: [../lib/plug_spec_a.py]\n")
    top = _write(tmp_path / "cfg" / "top.yaml", "base: base.yaml\nimports: [../lib/plug_spec_b.py, ../lib/plug_spec_a.py]\n"
                                                "model:\n  context:\n    kind: plug_b\n")
    other = _write(tmp_path / "other.yaml", "imports: [lib/plug_spec_a.py]\n")
    monkeypatch.chdir(tmp_path / "cwd")
    cfg = load_config([str(top), str(other)], ["imports=[plug_spec_c.py]", "model.context.kind=plug_c",
                                               "imports=plug_spec_d.py"])  # two on the command line add up
    assert [dict(i) for i in cfg.imports] == [
        {"name": "../lib/plug_spec_a.py", "path": str(a)}, {"name": "../lib/plug_spec_b.py", "path": str(b)},
        {"name": "plug_spec_c.py", "path": str(c)}, {"name": "plug_spec_d.py", "path": str(d)}]
    assert {"plug_a", "plug_b", "plug_c", "plug_d"} <= set(catalog.names("context")) and base.is_file()
    stored = config_from_dict(json.loads(json.dumps(dict(_container(cfg)))))
    assert [dict(i) for i in stored.imports] == [dict(i) for i in cfg.imports]  # a stored config keeps them as data


def _container(cfg):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg, resolve=True)


def test_a_module_name_is_an_import_too(tmp_path, monkeypatch, catalog_sandbox):
    _plugin(tmp_path / "plug_spec_module.py", "plug_m")
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = load_config(None, ["imports=plug_spec_module", "model.context.kind=plug_m"])
    assert dict(cfg.imports[0]) == {"name": "plug_spec_module", "path": str(tmp_path / "plug_spec_module.py")}


def test_bad_imports_are_named(tmp_path, catalog_sandbox):
    with pytest.raises(ConfigError, match=r"command line: imports: plug-in file not found: nothere.py \(looked for "):
        load_config(None, ["imports=[nothere.py]"])
    with pytest.raises(ConfigError, match="imports: no module 'no_such_module_xyz' on the Python path"):
        load_config(None, ["imports=[no_such_module_xyz]"])
    shadow = _plugin(tmp_path / "json.py", "shadow")  # a stem that is already a module
    with pytest.raises(ConfigError, match=rf"plug-in {shadow} would be imported as module 'json', but that name is already"):
        load_config(None, [f"imports=[{shadow}]"])


def test_a_stored_name_from_a_plug_in_not_imported_names_the_file(tmp_path, catalog_sandbox):
    plugin = _plugin(tmp_path / "plug_spec_stored.py", "plug_s")
    cfg = load_config(None, [f"imports=[{plugin}]", "model.context.kind=plug_s"])
    data = _container(cfg)
    del catalog.CATALOG["context"]["plug_s"]  # a process that did not import it
    with pytest.raises(ConfigError, match=rf"model.context.kind must be one of .*; got 'plug_s' \(registered by a plug-in "
                                          rf"of the run that wrote it: add imports=\[{plugin}\] to the command\)"):
        config_from_dict(data)


def test_a_version_3_config_with_a_plug_ins_options_migrates():
    """Version 3 stored every registered policy's options, a plug-in's too: a process without the
    plug-in refused it. Version 4 keeps the options of the policy in use."""
    data = _container(load_config(None, ["model.memory.policy=rmem", "model.memory.options.rmem.ucb_c=3"]))
    data["version"] = 3
    for key in ("network", "options"):
        data["model"].pop(key)
    data.pop("imports")
    data["model"]["memory"]["options"].update({"ppm": {"pick": False}, "lru": {"protect_first": False}})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cfg = config_from_dict(data)
    assert dict(cfg.model.memory.options) == {"rmem": {"usage_ema": 0.8, "ucb_c": 3.0, "ucb_offset": 8.0}}
    assert migrate(data)["model"]["memory"]["options"].keys() == {"rmem"} and data["version"] == 3
    assert cfg.model.network == "ppmstereo" and list(cfg.imports) == []


def test_build_model_dispatches_on_the_network_and_the_encoders_by_their_entries(catalog_sandbox):
    """A network, a feature encoder and a context encoder of a plug-in's, each one registration:
    ``build_model`` and the PPMStereo builder find them by name (no if-chain to extend)."""
    from dataclasses import dataclass

    import torch
    from torch import nn

    from ppmstereo.encoder.feature import build_cnn_feature_encoder
    from ppmstereo.networks import build_model

    @dataclass(frozen=True)
    class ToyNetOptions:
        scale: float = 1.0

    class ToyNet(nn.Module):
        def __init__(self, scale: float) -> None:
            super().__init__()
            self.scale = nn.Parameter(torch.tensor(scale))

    catalog.registrar("network", "toy_net", options=ToyNetOptions, summary="a toy")(
        lambda cfg: ToyNet(cfg.options.toy_net.scale))
    model = build_model(load_config(None, ["model.network=toy_net", "model.options.toy_net.scale=2"]).model)
    assert isinstance(model, ToyNet) and model.scale.item() == 2.0

    built = []
    catalog.register("encoder", "toy_cnn", lambda enc: built.append("encoder") or build_cnn_feature_encoder(enc),
                     summary="a toy")
    catalog.register("context", "toy_ctx", lambda ctx, channels: built.append(channels) or None, summary="a toy")
    tiny = str(ROOT / "configs" / "model" / "ppmstereo_tiny.yaml")
    model = build_model(load_config(tiny, ["model.encoder.kind=toy_cnn", "model.context.kind=toy_ctx"]).model)
    assert built == ["encoder", model.feature_encoder.out_channels] and model.context_encoder is None


def test_every_released_architecture_is_labelled_by_its_entry():
    from ppmstereo.convert.api import ARCHS
    from ppmstereo.model_loading import payload_label

    assert set(ARCHS) == set(catalog.names("arch")) == {"ppmstereo_official", "dynamicstereo", "ppmstereo_vda"}
    labels = {name: payload_label({"converted_from": {"arch": name, "setting": "SF"}}) for name in ARCHS}
    assert labels == {"ppmstereo_official": "PPMStereo (released weights, SF)",
                      "dynamicstereo": "DynamicStereo (released weights, SF)",
                      "ppmstereo_vda": "PPMStereo_VDA (released weights, SF)"}
    for name, arch in ARCHS.items():
        assert arch.manifest.is_file() and arch.preset.is_file() and arch.spec.name == name
