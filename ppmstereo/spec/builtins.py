"""The built-in entries of the catalog, and the options dataclasses of those that have options.

Every name a shipped config may hold is listed here, with the dotted path of the code that
builds it (imported only when a builder asks for it), so that reading and checking a config
imports no torch. A plug-in registers its own names the same way from its own file
(docs/architecture.md); nothing here needs an edit for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional

from ppmstereo.spec.catalog import register

# --------------------------------------------------------------------------------------------
# Kind-specific facts
# --------------------------------------------------------------------------------------------

#: the DatasetSpec fields only some datasets read; every other field applies to all of them
SPEC_OPTIONS = ("passes", "subsets", "things_test_subset", "windows")


@dataclass(frozen=True)
class DatasetInfo:
    """A dataset's facts: which of :data:`SPEC_OPTIONS` it reads (a spec setting another is refused)."""

    spec_options: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.spec_options) - set(SPEC_OPTIONS))
        if unknown:
            raise ValueError(f"{unknown} are not spec options; known: {SPEC_OPTIONS}")


@dataclass(frozen=True)
class ArchInfo:
    """A released architecture the converter knows (``scripts/convert_checkpoint.py --arch``).

    Attributes:
        label: the network's name in tables (``PPMStereo (released weights, SF)``).
        title: a longer name for the maintainers' tools (``tools``' runner and benchmarks).
        manifest: its tensor list, a file of ``ppmstereo/convert/manifests/``.
        preset: the model config that reproduces it, a file of ``configs/model/``.
        files: the authors' published file names -> their training setting (Table 1's column).
        speed_target: ours / released CPU time that ``tools/bench_released.py`` holds us to,
            or None (no released code to time against).
    """

    label: str
    title: str
    manifest: str
    preset: str
    files: Mapping[str, str] = field(default_factory=dict)
    speed_target: Optional[float] = None


def spec_options(entry: Any) -> tuple[str, ...]:
    """The :data:`SPEC_OPTIONS` a dataset entry reads (none when it was registered without facts)."""
    return entry.info.spec_options if isinstance(entry.info, DatasetInfo) else ()


#: ``convert_checkpoint(..., setting=)`` -> the training setting it records
SETTINGS = {"sf": "SF", "dr_sf": "DR + SF"}

# --------------------------------------------------------------------------------------------
# Options of the built-in memory policies (``model.memory.options.<policy>``; paper §3.6)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RandomOptions:
    """``model.memory.options.random``."""

    seed: int = 0  # the draws' seed (with the read-out number)


@dataclass(frozen=True)
class PPMOptions:
    """``model.memory.options.ppm``: the pick and its quality assessment (paper §3.6; Tables 3-5)."""

    pick: bool = True  # top-K on; off: every frame is read, still weighted by its score if play is on
    use_confidence: bool = True  # QAM term S^c
    # QAM's S^r factor: paper (avg-pool + L2) | official (max-pool, channel mean, cosine) | none
    similarity: str = "paper"
    pool_size: int = 4  # pooling factor of the similarity descriptor
    redundancy: str = "paper"  # QAM's regulariser R: paper exp(-t_k/T) | official exp(-n_k/(sum n + T)) | none


@dataclass(frozen=True)
class RMemOptions:
    """``model.memory.options.rmem``."""

    usage_ema: float = 0.8  # relevance smoothing
    ucb_c: float = 1.5  # exploration constant
    ucb_offset: float = 8.0  # read-count offset


# --------------------------------------------------------------------------------------------
# The entries
# --------------------------------------------------------------------------------------------

register("network", "ppmstereo", "ppmstereo.model:build_ppmstereo",
         summary="PPMStereo, PPMStereo_VDA and DynamicStereo: the coarse-to-fine cascade (model.*)")

register("encoder", "cnn", "ppmstereo.encoder.feature:build_cnn_feature_encoder",
         summary="residual CNN at 1/4 (DynamicStereo, PPMStereo)")
register("encoder", "vda_fpn", "ppmstereo.encoder.vda_fpn:build_vfm_feature_encoder",
         summary="CNN + frozen Video Depth Anything Small taps, decoded at 1/16, 1/8, 1/4 (PPMStereo_VDA)")

register("context", "split", None, summary="the left features' split alone (DynamicStereo)")
register("context", "cnn", "ppmstereo.encoder.context:build_context_cnn", summary="a residual CNN (ours)")
register("context", "convnext_v2_fpn", "ppmstereo.backbones.convnext_v2:build_convnext_fpn_context",
         summary="frozen ConvNeXt-V2-Tiny + FPN (PPMStereo)")

register("policy", "none", None, summary="no read-out: F_agg = F_cost")
register("policy", "latest", "ppmstereo.memory.bank:LatestSelector", summary="the K most recent frames up to t (FIFO bank)")
register("policy", "memflow", "ppmstereo.memory.bank:MemFlowSelector",
         summary="frame t and the previous frame (FIFO of one past frame)")
register("policy", "xmem", "ppmstereo.memory.bank:XMemSelector",
         summary="bank of K frames, least-used evicted, first/newest protected")
register("policy", "rmem", "ppmstereo.memory.bank:RMemSelector", options=RMemOptions,
         summary="bank of K frames, first kept, oldest (train) / UCB (test) evicted")
register("policy", "full", "ppmstereo.memory.policies:FullSelector", summary="all T frames")
register("policy", "random", "ppmstereo.memory.policies:RandomSelector", options=RandomOptions,
         summary="K frames drawn at random (seeded)")
register("policy", "ppm", "ppmstereo.memory.policies:PPMSelector", options=PPMOptions,
         summary="the K frames with the highest QAM score (ours)")

register("dataset", "synthetic", "ppmstereo.data.registry:build_synthetic", info=DatasetInfo(),
         summary="procedural stereo videos, the embedded default (no download)")
register("dataset", "sceneflow", "ppmstereo.data.registry:build_sceneflow",
         info=DatasetInfo(("passes", "subsets", "things_test_subset")), summary="SceneFlow (FlyingThings3D, Monkaa, Driving)")
register("dataset", "dynamic_replica", "ppmstereo.data.registry:build_dynamic_replica",
         info=DatasetInfo(("windows",)), summary="Dynamic Replica")
register("dataset", "sintel", "ppmstereo.data.registry:build_sintel", info=DatasetInfo(("passes",)),
         summary="MPI Sintel stereo, whole scenes")
register("dataset", "south_kensington", "ppmstereo.data.registry:build_south_kensington", info=DatasetInfo(),
         summary="South Kensington SV, real stereo videos")

register("arch", "ppmstereo_official", "ppmstereo.convert.specs.ppmstereo_official:SPEC",
         summary="the released PPMStereo (573 tensors)",
         info=ArchInfo(label="PPMStereo", title="PPMStereo (official preset)", manifest="ppmstereo_official.json",
                       preset="ppmstereo_official.yaml", speed_target=0.75,
                       files={"ppmstereo_stereo_sf.pth": "SF", "ppmstereo_dr_sf.pth": "DR + SF"}))
register("arch", "dynamicstereo", "ppmstereo.convert.specs.dynamicstereo:SPEC",
         summary="the released DynamicStereo (274 tensors)",
         info=ArchInfo(label="DynamicStereo", title="DynamicStereo", manifest="dynamicstereo.json",
                       preset="dynamicstereo.yaml", speed_target=0.85,
                       files={"dynamic_stereo_sf.pth": "SF", "dynamic_stereo_dr_sf.pth": "DR + SF"}))
register("arch", "ppmstereo_vda", "ppmstereo.convert.specs.ppmstereo_vda:SPEC",
         summary="the released code's PPMStereo_VDA (964 tensors; no published file: a user's own)",
         info=ArchInfo(label="PPMStereo_VDA", title="PPMStereo_VDA", manifest="ppmstereo_vda.json",
                       preset="ppmstereo_vda.yaml"))

__all__ = ["SETTINGS", "SPEC_OPTIONS", "spec_options", "ArchInfo", "DatasetInfo", "PPMOptions", "RMemOptions", "RandomOptions"]
