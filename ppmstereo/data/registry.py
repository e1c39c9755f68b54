"""``name -> factory`` registry and :func:`build_dataset`, the one entry point from config.

A factory takes ``(spec, data_cfg, augmentor)`` and returns a dataset; ``build_dataset`` builds
every :class:`~ppmstereo.config.DatasetSpec` of ``data_cfg.<split>``, oversamples it ``repeat``
times and concatenates the parts. The factories are catalog entries (``ppmstereo/spec/builtins.py``
lists the built-ins below by name; a plug-in file registers its own with :func:`register_dataset`),
each with the spec options it reads; the config check at load refuses a spec setting another one.
Its root is ``data.roots.<name>`` (an open mapping: a new dataset needs no schema edit).
Augmentation (``data_cfg.augment``) is built only for the ``train`` split and only when
``augment.enabled`` is true.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Optional, Sequence

from torch.utils.data import Dataset

from ppmstereo.data.base import Augmentor, ConcatStereo, RepeatStereo, ground_truth_gap
from ppmstereo.spec.builtins import DatasetInfo
from ppmstereo.spec.catalog import lookup, registrar

Factory = Callable[[Any, Any, Optional[Augmentor]], Dataset]
BUILD_SPLITS = ("train", "val", "test")


def register_dataset(name: str, options: Sequence[str] = (), summary: str = "") -> Callable[[Factory], Factory]:
    """Decorator: register ``factory(spec, data_cfg, augmentor)`` in the catalog as dataset
    ``name``; ``options`` are the spec options it reads beyond the common ones (``passes``,
    ``subsets``, ``things_test_subset``, ``windows``); a spec setting another one is refused at load."""
    return registrar("dataset", name, info=DatasetInfo(tuple(options)), summary=summary)


def _given_root(data_cfg: Any, name: str) -> Optional[str]:
    """``data.roots.<name>`` as given, or None."""
    return data_cfg.roots.get(name) if "roots" in data_cfg else None


def dataset_root(data_cfg: Any, name: str) -> Path:
    """``data.roots.<name>``, or an error naming the key that is not given."""
    given = _given_root(data_cfg, name)
    if given is None:
        raise FileNotFoundError(f"data.roots.{name} is not given: add data.roots.{name}=DIR (its dataset root)")
    return Path(str(given))


def build_synthetic(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> Dataset:
    """Clip length comes from ``data.synthetic.num_frames`` (train) / ``eval_frames`` (val, test);
    ``spec.sample_len`` does not apply to the generator, ``spec.first_n_frames`` truncates."""
    from ppmstereo.data.synthetic import SyntheticStereoVideo

    syn = data_cfg.synthetic
    counts = {"train": syn.num_train, "val": syn.num_val, "test": syn.num_test}
    if spec.split not in counts:
        raise ValueError(f"synthetic split must be one of {sorted(counts)}, got {spec.split!r}")
    frames = syn.num_frames if spec.split == "train" else syn.eval_frames
    if spec.first_n_frames > 0:
        frames = min(frames, spec.first_n_frames)
    return SyntheticStereoVideo(
        spec.split, counts[spec.split], frames, syn.height, syn.width, seed=syn.seed,
        clean=syn.clean, augmentor=augmentor, aug_seed=data_cfg.augment.seed, degraded_prob=syn.degraded_prob,
        dropout_prob=syn.dropout_prob,
    )


def build_sceneflow(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> Dataset:
    from ppmstereo.data.sceneflow import SceneFlow

    return SceneFlow(
        dataset_root(data_cfg, "sceneflow"), split=spec.split, sample_len=spec.sample_len, passes=list(spec.passes),
        subsets=list(spec.subsets), things_test_subset=spec.things_test_subset,
        first_n_frames=spec.first_n_frames, sequences=list(spec.sequences), augmentor=augmentor,
        seed=data_cfg.augment.seed,
    )


def build_dynamic_replica(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> Dataset:
    from ppmstereo.data.dynamic_replica import DynamicReplica

    return DynamicReplica(
        dataset_root(data_cfg, "dynamic_replica"), split=spec.split, sample_len=spec.sample_len,
        first_n_frames=spec.first_n_frames, sequences=list(spec.sequences), augmentor=augmentor,
        seed=data_cfg.augment.seed, windows=spec.windows,
    )


def build_sintel(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> Dataset:
    """Whole scenes; ``spec.sample_len`` does not apply (Sintel is evaluated per scene)."""
    from ppmstereo.data.sintel import SintelStereo

    return SintelStereo(
        dataset_root(data_cfg, "sintel"), passes=list(spec.passes), first_n_frames=spec.first_n_frames,
        sequences=list(spec.sequences), augmentor=augmentor, seed=data_cfg.augment.seed,
    )


def build_south_kensington(spec: Any, data_cfg: Any, augmentor: Optional[Augmentor]) -> Dataset:
    from ppmstereo.data.south_kensington import SouthKensington

    return SouthKensington(
        dataset_root(data_cfg, "south_kensington"), sample_len=spec.sample_len, first_n_frames=spec.first_n_frames,
        sequences=list(spec.sequences), augmentor=augmentor, seed=data_cfg.augment.seed,
    )


def _root_hint(data_cfg: Any, name: str) -> str:
    """``data.roots.<name>=<given> (<absolute>)`` for a dataset read from a root, else nothing."""
    given = _given_root(data_cfg, name)
    if given is None:
        return ""
    return f"data.roots.{name}={given} ({Path(str(given)).resolve()}): "


def build_augmentor(aug_cfg: Any) -> Optional[Augmentor]:
    """The training augmentation of ``data.augment`` (``None`` when disabled)."""
    if not aug_cfg.enabled:
        return None
    from ppmstereo.data.augment import StereoVideoAugmentor

    return StereoVideoAugmentor.from_config(aug_cfg)


def build_dataset(data_cfg: Any, split: str) -> Dataset:
    """The dataset mixture ``data_cfg.<split>`` (``split`` in train | val | test).

    Args:
        data_cfg: ``cfg.data`` of :func:`ppmstereo.config.load_config`.
        split: which list of :class:`DatasetSpec` to build; augmentation only for ``train``.

    Returns:
        A dataset of contract samples (a :class:`ConcatStereo` over the specs) with ``set_epoch``.

    Raises:
        ValueError: unknown split or dataset name, empty list; FileNotFoundError: missing roots,
            or a ``train`` dataset with a clip without ground truth (e.g. a missing depth file).
    """
    if split not in BUILD_SPLITS:
        raise ValueError(f"split must be one of {BUILD_SPLITS}, got {split!r}")
    specs = list(getattr(data_cfg, split))
    if not specs:
        raise ValueError(f"data.{split} lists no datasets")
    augmentor = build_augmentor(data_cfg.augment) if split == "train" else None
    parts = []
    for spec in specs:
        factory = lookup("dataset", spec.name, f"data.{split}[{len(parts)}].name").load()
        try:
            ds = factory(spec, data_cfg, augmentor)
        except FileNotFoundError as exc:  # name the key and the absolute path, keep the expected tree
            raise FileNotFoundError(f"data.{split}[{len(parts)}] ({spec.name}, split {spec.split!r}): "
                                    f"{_root_hint(data_cfg, spec.name)}{exc}") from None
        missing = ground_truth_gap(ds) if split == "train" else None
        if missing:  # found now, not in the collate of a batch hours into the run
            raise FileNotFoundError(f"data.train[{len(parts)}] ({spec.name}, split {spec.split!r}): "
                                    f"training needs ground truth for every clip: {missing}")
        parts.append(ds if spec.repeat == 1 else RepeatStereo(ds, spec.repeat))
    return ConcatStereo(parts)


def build_spec_dataset(data_cfg: Any, split: str, spec: Any) -> Dataset:
    """One spec of ``data_cfg.<split>`` on its own, built as :func:`build_dataset` builds it
    (``repeat`` and, for ``train``, augmentation included): for per-dataset counts and checks."""
    from omegaconf import OmegaConf

    return build_dataset(OmegaConf.merge(data_cfg, {split: [OmegaConf.to_container(spec)]}), split)
