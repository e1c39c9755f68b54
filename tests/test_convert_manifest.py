"""Tensor manifests: the packaged ones, validation errors, and the specs' unused lists."""

import json

import pytest

from ppmstereo.convert.api import ARCHS
from ppmstereo.convert.errors import ConversionError
from ppmstereo.convert.manifest import MANIFESTS_DIR, packaged_manifest, read_manifest


@pytest.mark.parametrize(
    "name,tensors,elements",
    [("ppmstereo_official", 573, 67_232_018), ("dynamicstereo", 274, 21_471_984)],
)
def test_packaged_manifests(name, tensors, elements):
    manifest = packaged_manifest(name)
    assert manifest.num_tensors == tensors and manifest.num_elements == elements
    assert manifest.tensors[0].name == "time_embed" and manifest.tensors[0].shape == (1, 5, 256)
    assert {t.dtype for t in manifest.tensors} == {"float32"}
    assert ARCHS[name].manifest == MANIFESTS_DIR / f"{name}.json"


def test_manifests_live_in_the_package():
    assert {p.name for p in MANIFESTS_DIR.glob("*.json")} >= {
        "ppmstereo_official.json",
        "dynamicstereo.json",
    }
    for path in MANIFESTS_DIR.glob("*.json"):
        assert "shared" not in json.loads(path.read_text())["source"]


@pytest.mark.parametrize("arch", sorted(ARCHS))
def test_unused_lists_name_manifest_tensors(arch):
    """Each stored-but-unused entry exists in its manifest and says why it is unused."""
    architecture = ARCHS[arch]
    names = set(architecture.load_manifest().names)
    unused = architecture.spec.unused
    assert unused and {u.name for u in unused} <= names
    assert all(len(u.reason) > 20 for u in unused)


def test_official_unused_list_is_the_checked_one():
    unused = ARCHS["ppmstereo_official"].spec.unused_names
    assert {
        "cnet.convnext.norm.weight",
        "cnet.convnext.norm.bias",
        "cnet.convnext.head.weight",
        "cnet.convnext.head.bias",
    } <= unused
    assert (
        "update_block16.encoder.init_conv.0.weight" not in unused
    )  # 1/16 creates the motion state
    assert len(unused) == 17 and len(ARCHS["dynamicstereo"].spec.unused_names) == 5


@pytest.mark.parametrize(
    "data,needle",
    [
        ({"tensors": []}, "expected an object with 'source' and 'tensors'"),
        (
            {"source": "s", "num_tensors": 2, "tensors": [["a", [1], "float32"]]},
            "num_tensors=2 but the list has 1",
        ),
        (
            {"source": "s", "num_elements": 5, "tensors": [["a", [2, 2], "float32"]]},
            "num_elements=5 but the list has 4",
        ),
        (
            {"source": "s", "tensors": [["a", [1], "float32"], ["a", [1], "float32"]]},
            "duplicate tensor names ['a']",
        ),
        ({"source": "s", "tensors": [["a", "float32"]]}, "bad tensor row"),
    ],
)
def test_invalid_manifests(tmp_path, data, needle):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ConversionError) as exc:
        read_manifest(path)
    assert needle in str(exc.value) and "m.json" in str(exc.value) and "\n" not in str(exc.value)


def test_missing_and_unparsable_manifest(tmp_path):
    with pytest.raises(ConversionError, match="manifest not found.*absent.json"):
        read_manifest(tmp_path / "absent.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConversionError, match="cannot read manifest .*bad.json"):
        read_manifest(tmp_path / "bad.json")
    with pytest.raises(ConversionError, match="no packaged manifest 'nope'"):
        packaged_manifest("nope")
