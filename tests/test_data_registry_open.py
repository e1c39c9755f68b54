"""A new dataset needs no schema edit: its root is data.roots.<name> (open), a missing root is
named, and a spec option the dataset does not declare is refused by name."""

import pytest

from ppmstereo.config import ConfigError, load_config
from ppmstereo.data import build_dataset
from ppmstereo.data import registry
from ppmstereo.data.synthetic import SyntheticStereoVideo


@pytest.fixture
def toy(catalog_sandbox):
    """A dataset registered for this test only, reading its root and no spec option."""
    seen = {}

    @registry.register_dataset("toy_ds")
    def _toy(spec, data_cfg, augmentor):
        seen["root"] = registry.dataset_root(data_cfg, "toy_ds")
        return SyntheticStereoVideo("test", 1, 2, 32, 64, seed=0)

    return seen


def test_a_new_datasets_root_is_an_open_key(toy, tmp_path):
    cfg = load_config(None, [f"data.roots.toy_ds={tmp_path}", "data.test=[{name: toy_ds, split: test}]"])
    assert len(build_dataset(cfg.data, "test")) == 1 and toy["root"] == tmp_path


def test_a_missing_root_is_named(toy):
    cfg = load_config(None, ["data.test=[{name: toy_ds, split: test}]"])
    with pytest.raises(FileNotFoundError, match=r"data.roots.toy_ds is not given: add data.roots.toy_ds=DIR"):
        build_dataset(cfg.data, "test")


def test_an_undeclared_option_is_refused_where_the_config_is_read(toy):
    with pytest.raises(ConfigError, match=r"command line: data.test\[0\].passes=\['final'\] is not an option of "
                                          r"'toy_ds' \(it reads none"):
        load_config(None, ["data.test=[{name: toy_ds, split: test, passes: [final]}]"])
    with pytest.raises(ConfigError, match=r"data.test\[0\].name must be one of synthetic, .*toy_ds; got 'nosuch'"):
        load_config(None, ["data.test=[{name: nosuch, split: test}]"])
    with pytest.raises(ValueError, match="are not spec options"):
        registry.register_dataset("bad", options=("stride",))
