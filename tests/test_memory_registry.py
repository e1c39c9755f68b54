"""The policies in the catalog: one entry per policy, what each selector declares matches what it does,
its options come from ``model.memory.options.<policy>`` (the policy in use's only are stored), and
version 2's flat keys still load."""

import json
import warnings
from pathlib import Path

import pytest
import torch

from ppmstereo.spec.choices import ChoiceError
from ppmstereo.config import CONFIG_VERSION, ConfigError, config_from_dict, load_config, migrate
from ppmstereo.memory import build_selector, policy_entry, policy_names
from ppmstereo.memory.base import MemoryKeys, MemoryState
from ppmstereo.memory.registry import register_policy
from ppmstereo.spec.options import option_values

from _memory import memory_node

ROOT = Path(__file__).resolve().parents[1]
V2 = Path(__file__).resolve().parent / "data" / "config_v2_rmem.json"
BUILT_IN = ("none", "full", "memflow", "latest", "random", "xmem", "rmem", "ppm")


def test_every_built_in_policy_is_registered_and_in_the_docstring_table():
    import ppmstereo.memory as memory

    assert set(BUILT_IN) <= set(policy_names())
    for name in BUILT_IN:
        assert f"\n{name} " in memory.__doc__, name
        assert policy_entry(name).summary


@pytest.mark.parametrize("policy", [p for p in BUILT_IN if p != "none"])
def test_declarations_match_what_the_selector_does(policy):
    """``needs_valid``: ``select`` returns a mask; ``extra_frame_axes``: the state it keeps per frame."""
    sel = build_selector(memory_node(policy, k=2))
    b, t = 2, 4
    keys = MemoryKeys(q=torch.randn(b, t, 3, 2, 2), k=torch.randn(b, t, 3, 2, 2))
    state = MemoryState(counts=torch.zeros(b, t, t), extra=sel.init_extra(b, t, torch.device("cpu")))
    selection = sel.select(keys, torch.rand(b, t, 1, 2, 2), state, training=False)
    assert (selection.valid is not None) == type(sel).needs_valid
    assert set(state.extra) == set(type(sel).extra_frame_axes)
    for key, axes in type(sel).extra_frame_axes.items():
        assert state.extra[key].shape[1:1 + axes] == (t,) * axes
    assert type(sel).needs_mass == (policy in ("xmem", "rmem"))


def test_options_come_from_the_policy_node_and_are_checked():
    cfg = load_config(None, ["model.memory.policy=rmem", "model.memory.options.rmem.ucb_c=2"])
    assert cfg.model.memory.options.rmem.ucb_c == 2.0 and isinstance(cfg.model.memory.options.rmem.ucb_c, float)
    assert build_selector(cfg.model.memory).ucb_c == 2.0
    assert list(cfg.model.memory.options) == ["rmem"]  # the policy in use's options only are written out
    assert list(load_config(None, ["model.memory.policy=none"]).model.memory.options) == []
    for override, match in (("model.memory.options.rmem.ucbc=2", r"ucbc is not an option of policy 'rmem' \(its options"),
                            ("model.memory.options.ppm.pick=3", "must be a bool"),
                            ("model.memory.options.ppm.similarity=foo", "must be one of paper, official, none"),
                            ("model.memory.options.nosuch.x=1", "model.memory.options.nosuch must be one of none, "),
                            ("model.memory.options.random.seed=true", "seed must be a int like its default 0; got True"),
                            ("model.memory.options.rmem.ucb_c=true", "ucb_c must be a float like its default 1.5"),
                            ("model.memory.policy=nosuch", "model.memory.policy must be one of none, ")):
        with pytest.raises(ConfigError, match=match) as info:
            load_config(None, [override])
        assert str(info.value).startswith("command line:")
    with pytest.raises(ChoiceError, match="ucb_offset"):
        option_values(policy_entry("rmem"), {"ucb_offset": "far"}, "model.memory.options.rmem")


def test_a_flat_key_of_version_2_is_moved_with_a_warning(tmp_path):
    with pytest.warns(FutureWarning, match=r"model.memory.similarity is now model.memory.options.ppm.similarity"):
        cfg = load_config(None, ["model.memory.similarity=none"])
    assert cfg.model.memory.options.ppm.similarity == "none" and "similarity" not in cfg.model.memory
    old_file = tmp_path / "old.yaml"
    old_file.write_text("model:\n  memory:\n    policy: random\n    seed: 7\n    use_confidence: false\n")
    with pytest.warns(FutureWarning, match=str(old_file)):
        cfg = load_config(str(old_file))
    assert cfg.model.memory.options == {"random": {"seed": 7}}  # ppm's moved key: checked, not in use
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the shipped configs use today's keys
        for path in sorted((ROOT / "configs").rglob("*.yaml")):
            load_config(str(path))


def test_a_stored_version_2_config_migrates_and_its_checkpoint_loads(tmp_path):
    """A checkpoint's config written by version 2 (flat keys: rmem with its options changed, PPM's
    pick and similarity changed, random's seed) loads with every value where version 3 keeps it."""
    from ppmstereo.checkpoint import save_checkpoint
    from ppmstereo.networks import build_model
    from ppmstereo.model_loading import build_model_from_checkpoint
    from ppmstereo.training.resume_check import config_changes

    old = json.loads(V2.read_text())
    memory = old["model"]["memory"]
    assert old["version"] == 2 and memory["ucb_c"] == 2.5 and "options" not in memory
    new = migrate(old)
    assert new["version"] == CONFIG_VERSION and "ucb_c" in old["model"]["memory"]  # the input is unchanged
    opts = new["model"]["memory"]["options"]
    assert opts["rmem"] == {"usage_ema": 0.6, "ucb_c": 2.5, "ucb_offset": 8.0}
    assert list(opts) == ["rmem"]  # version 3 -> 4: the options of the policy in use only
    cfg = config_from_dict(old)
    sel = build_selector(cfg.model.memory)
    assert (sel.ema, sel.ucb_c, sel.ucb_offset) == (0.6, 2.5, 8.0)
    model = build_model(cfg.model)
    path = tmp_path / "v2.pt"
    save_checkpoint(path, {"config": old, "model": model.state_dict(), "step": 1})
    loaded, loaded_cfg = build_model_from_checkpoint(path)
    assert loaded_cfg.model.memory.options.rmem.ucb_c == 2.5
    # resuming it with the same settings in today's keys is no mismatch
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        today = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"), [
            "model.memory.policy=rmem", "model.memory.options.rmem.ucb_c=2.5", "model.memory.options.rmem.usage_ema=0.6",
            "model.memory.options.ppm.similarity=official", "model.memory.options.ppm.pick=false",
            "model.memory.options.random.seed=3", "train.steps=1",
            "model.train_iters=4", "model.test_iters=8", "train.val_every=450",
            "data.synthetic.num_frames=5"])  # the recipe of then
    changes = config_changes(old, today, 1, 1)
    assert not changes.refused and not changes.allowed, changes.describe()


def test_a_policy_registered_twice_or_without_defaults_is_refused():
    from dataclasses import dataclass

    with pytest.raises(ValueError, match="registered twice"):
        register_policy("ppm")(type("Again", (), {"from_config": classmethod(lambda cls, c, o: cls())}))

    @dataclass(frozen=True)
    class NoDefault:
        x: int

    with pytest.raises(TypeError, match=r"fields \['x'\] need defaults"):
        register_policy("nodefault", options=NoDefault)
    assert "nodefault" not in policy_names()


def test_an_old_key_in_an_evaluation_config_is_read_as_todays(tmp_path):
    from ppmstereo.evaluation.model_keys import given_model_keys

    path = tmp_path / "eval.yaml"
    path.write_text("model:\n  memory:\n    similarity: none\n    k: 3\n")
    assert given_model_keys([str(path)], ["model.memory.ucb_c=2"]) == [
        "memory.options.ppm.similarity", "memory.k", "memory.options.rmem.ucb_c"]
