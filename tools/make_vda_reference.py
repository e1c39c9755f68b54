"""Reference outputs for the PPMStereo_VDA port, from the upstream and released code.

    python tools/make_vda_reference.py --vda VDA_CLONE --released-ppm PPM_CLONE \
        --released-site SITE_DIR --out tests/data/vda

``VDA_CLONE`` is DepthAnything/Video-Depth-Anything (commit 4f5ae23), ``PPM_CLONE``
cocowy1/PPMStereo (69e9e5e), ``SITE_DIR`` a folder with ``einops`` and ``unfoldNd``
(``pip install --no-deps --target DIR einops unfoldNd``; not ppmstereo dependencies). Their
Python files are copied into a temporary folder; the imports their forwards never use are
stubbed where missing (``tqdm``, ``torchvision``, ``easydict``; ``cv2`` if absent), and in the
released ``ppmstereo_VDA.py`` only what a CPU needs is changed: the VDA file load from
``./ckpt`` is skipped (and, as for the equivalence grid, the ConvNeXt context's), ``.to('cuda')`` dropped, and the bf16 casts around ``flash_attn_func``
removed (SDPA stands in for ``flash_attn``, and ``timm``'s two names where timm is
missing, as for the equivalence grid: ``release_runner``). Weights are the equivalence rule's
(``ppmstereo.convert.rule_weights``, seed 0) by the release's tensor names (the VDA's as
PPMStereo_VDA's ``backbone.*``); the 8 frame tables keep their sinusoid values. Also written: the
release's tensor manifest (``--manifest``, default ``ppmstereo/convert/manifests/ppmstereo_vda.json``). Written, float32:

* ``upstream_vda.npz``: for two inputs (``vda_a``: B = 1, T = 3, 28x56; ``vda_b``: B = 2, T = 2,
  42x28, both ``torch.randn`` of a fixed seed, stored) upstream's ``forward`` (depth) and its
  head tensors ``layer1..4_rn``, ``path_4``, ``path_3`` (after their temporal modules) and
  ``path_2``, read by forward hooks;
* ``released_vfm.npz``: the release's ``MultiLevelEncoder_VFM`` (names ``fnet.*``) on two
  views and four given tap maps (stored): its three outputs per view (2 frames of 32x64 each);
* ``released_ppmstereo_vda.npz``: the release's ``PPMStereo_VDA`` (``use_3d_update_block``,
  ``different_update_blocks``, the SST/time attention, as the released PPMStereo) on the
  ``release_runner.make_clip`` clip (T = 2, 64x256, N = 2), eval mode, ``test_mode=True``, with
  its ``backbone`` replaced by a module that returns the reading-A taps of upstream's VDA at the
  rule weights (7/8 resize of the [-1, 1] images, as the release's wrapper): the final
  disparity (our sign); the clip is regenerated from ``clip_seed``.

``tests/test_vda.py`` and ``tests/test_vda_released.py`` compare our modules with these.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import types
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from release_runner import PPM_PATCHES, make_clip, timm_works, write_shims  # noqa: E402
from ppmstereo.convert.rule_weights import rule_tensor  # noqa: E402

VDA_INPUTS = {"vda_a": (1, 3, 28, 56), "vda_b": (2, 2, 42, 28)}  # (B, T, H, W)
HEAD_TENSORS = ("layer1_rn", "layer2_rn", "layer3_rn", "layer4_rn", "path_4", "path_3", "path_2")
CLIP = dict(frames=2, height=64, width=256, iters=2)  # the release's floor pooling needs W >= 256 here
VDA_PATCHES = (  # (text, replacement, expected count) in the released models/core/ppmstereo_VDA.py
    (".to(dtype=torch.bfloat16)", "", 6),
    ("self.backbone.load_state_dict(torch.load(f'./ckpt/vpt/vpt_{encoder}.pth', map_location='cpu'), strict=True)",
     "pass  # make_vda_reference: no file load (rule weights)", 1),
    ("self.backbone = self.backbone.to('cuda').eval()", "self.backbone = self.backbone.eval()", 1),
)


def _stub_missing() -> None:
    """Stand-ins for imports the forwards never use, only where the real module is absent."""
    def stub(name: str, **attrs: object) -> types.ModuleType:
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        sys.modules[name] = mod
        return mod

    for name, attrs in (("tqdm", {"tqdm": lambda x, **k: x}), ("easydict", {"EasyDict": _EasyDict}),
                        ("cv2", {"INTER_CUBIC": 2, "INTER_AREA": 3})):
        try:
            __import__(name)
        except ImportError:
            stub(name, **attrs)
    try:
        import torchvision.transforms  # noqa: F401
    except ImportError:
        tv = stub("torchvision")
        tv.transforms = stub("torchvision.transforms", Compose=lambda x: x)


class _EasyDict(dict):
    __getattr__ = dict.__getitem__


def rule_state(module: torch.nn.Module, prefix: str = "") -> dict[str, torch.Tensor]:
    """The rule's weights by ``prefix + name``; frame-table buffers (``.pe``) keep their values."""
    return {k: (v.clone() if k.endswith(".pe") else rule_tensor(prefix + k, v.shape))
            for k, v in module.state_dict().items()}


def upstream_vda(work: Path, clone: Path) -> torch.nn.Module:
    """Upstream's VideoDepthAnything Small at the rule weights, eval mode."""
    dest = work / "vda"
    for folder in ("video_depth_anything", "utils"):
        shutil.copytree(clone / folder, dest / folder)
    sys.path.insert(0, str(dest))
    from video_depth_anything.video_depth import VideoDepthAnything

    net = VideoDepthAnything(encoder="vits", features=64, out_channels=[48, 96, 192, 384])
    net.load_state_dict(rule_state(net, "backbone."), strict=True)  # named as PPMStereo_VDA's backbone
    return net.eval()


def head_hooks(net: torch.nn.Module, store: dict[str, torch.Tensor]) -> list:
    """Record the head tensors of one forward into ``store`` ((B*T, C, h, w) each)."""
    head, scratch = net.head, net.head.scratch

    def keep(name: str, five_d: bool = False):
        def hook(_m, _i, out):
            x = out[0] if isinstance(out, tuple) else out
            store[name] = (x.permute(0, 2, 1, 3, 4).flatten(0, 1) if five_d else x).detach().clone()
        return hook

    hooks = [getattr(scratch, f"layer{i}_rn").register_forward_hook(keep(f"layer{i}_rn")) for i in range(1, 5)]
    hooks.append(head.motion_modules[2].register_forward_hook(keep("path_4", five_d=True)))
    hooks.append(head.motion_modules[3].register_forward_hook(keep("path_3", five_d=True)))
    hooks.append(scratch.refinenet2.register_forward_hook(keep("path_2")))
    return hooks


def make_upstream(net: torch.nn.Module) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key, (b, t, h, w) in VDA_INPUTS.items():
        x = torch.randn(b, t, 3, h, w, generator=torch.Generator().manual_seed(7 + h))
        store: dict[str, torch.Tensor] = {}
        hooks = head_hooks(net, store)
        with torch.no_grad():
            out[f"{key}/depth"] = net(x).numpy()
        for hk in hooks:
            hk.remove()
        out[f"{key}/input"] = x.numpy()
        out.update({f"{key}/{name}": store[name].numpy() for name in HEAD_TENSORS})
    return out


class TapsFromUpstream(torch.nn.Module):
    """Stands in for the release's ``backbone``: reading-A taps of upstream's VDA on
    ``(2*B*T, 3, H, W)`` [-1, 1] images, after the release's 7/8 resize."""

    def __init__(self, vda: torch.nn.Module) -> None:
        super().__init__()
        object.__setattr__(self, "vda", vda)  # not a submodule: its weights stay out of the state dict

    def forward(self, images: torch.Tensor, t: int) -> list[torch.Tensor]:
        h, w = images.shape[-2:]
        x = F.interpolate(images, size=(int(h * 7 / 8), int(w * 7 / 8)), mode="bilinear", align_corners=False)
        store: dict[str, torch.Tensor] = {}
        hooks = head_hooks(self.vda, store)
        with torch.no_grad():
            self.vda(x.unflatten(0, (-1, t)))
        for hk in hooks:
            hk.remove()
        return [store[f"layer{i}_rn"] for i in range(1, 5)]


def stage_release(work: Path, clone: Path) -> None:
    dest = work / "ppm"
    shutil.copytree(clone / "models", dest / "models", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    path = dest / "models" / "core" / "ppmstereo_VDA.py"
    text = path.read_text()
    for old, new, count in VDA_PATCHES:
        if text.count(old) != count:
            raise SystemExit(f"{path}: expected {count}x {old!r}, found {text.count(old)}; is this cocowy1/PPMStereo @69e9e5e?")
        text = text.replace(old, new)
    path.write_text(text)
    for rel, old, new, count in PPM_PATCHES:  # the ConvNeXt context's absolute-path load, as the grid's
        if rel.endswith("convnext.py"):
            conv = dest / rel
            conv.write_text(conv.read_text().replace(old, new))
    shims = write_shims(work, real_timm=timm_works(sys.path))  # flash_attn (SDPA) and, if needed, timm
    sys.path[:0] = [str(shims), str(dest)]


def make_released(vda: torch.nn.Module) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list]:
    from models.core.extractor import MultiLevelEncoder_VFM
    from models.core.ppmstereo_VDA import PPMStereo_VDA

    gen = torch.Generator().manual_seed(11)
    enc = MultiLevelEncoder_VFM(output_dim=256, norm_fn="instance", dropout=0).eval()
    enc.load_state_dict(rule_state(enc, "fnet."), strict=True)
    views = [torch.rand(2, 3, 32, 64, generator=gen) * 2 - 1 for _ in range(2)]
    taps = [torch.randn(4, 64, 32 // s, 64 // s, generator=gen) for s in (4, 8, 16, 32)]
    with torch.no_grad():
        f4, f8, f16 = enc(views, taps)
    vfm = {"left": views[0].numpy(), "right": views[1].numpy(), **{f"tap{i}": t.numpy() for i, t in enumerate(taps)}}
    for name, pair in (("out4", f4), ("out8", f8), ("out16", f16)):
        vfm[f"{name}_left"], vfm[f"{name}_right"] = pair[0].numpy(), pair[1].numpy()

    net = PPMStereo_VDA(num_frames=5, attention_type="self_stereo_temporal_update_time_update_space",
                        use_3d_update_block=True, different_update_blocks=True, use_convex_3d=True)
    manifest = [[k, list(v.shape), str(v.dtype).replace("torch.", "")] for k, v in net.state_dict().items()]
    del net.backbone
    net.backbone = TapsFromUpstream(vda)
    net.load_state_dict(rule_state(net), strict=True)
    net.eval()
    left, right = make_clip(CLIP["frames"], CLIP["height"], CLIP["width"], seed=0)
    with torch.no_grad():
        flow = net(left, right, iters=CLIP["iters"], test_mode=True)
    full = {"clip_seed": np.array(0), "disparity": (-flow[:, :, :1]).numpy()}
    return vfm, full, manifest


def write_manifest(path: Path, tensors: list) -> None:
    """The release's PPMStereo_VDA tensors in the ``ppmstereo.convert.manifest`` format."""
    data = {
        "source": "cocowy1/PPMStereo @69e9e5e, PPMStereo_VDA(num_frames=5, attention_type="
                  "'self_stereo_temporal_update_time_update_space', use_3d_update_block=True, "
                  "different_update_blocks=True, use_convex_3d=True), backbone = VideoDepthAnything(encoder='vits', "
                  "features=64, out_channels=[48, 96, 192, 384]): no checkpoint of it is published",
        "num_tensors": len(tensors),
        "num_elements": int(sum(np.prod(shape) for _, shape, _ in tensors)),
        "tensors": tensors,
    }
    path.write_text(json.dumps(data, indent=0) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vda", required=True, type=Path, help="clone of DepthAnything/Video-Depth-Anything")
    parser.add_argument("--released-ppm", required=True, type=Path, help="clone of cocowy1/PPMStereo")
    parser.add_argument("--released-site", required=True, help="folder with einops and unfoldNd")
    parser.add_argument("--out", type=Path, default=REPO / "tests" / "data" / "vda")
    parser.add_argument("--manifest", type=Path, default=REPO / "ppmstereo" / "convert" / "manifests" / "ppmstereo_vda.json")
    args = parser.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    sys.path.append(args.released_site)
    _stub_missing()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        vda = upstream_vda(work, args.vda)
        np.savez_compressed(args.out / "upstream_vda.npz", **make_upstream(vda))
        stage_release(work, args.released_ppm)
        vfm, full, manifest = make_released(vda)
    np.savez_compressed(args.out / "released_vfm.npz", **vfm)
    np.savez_compressed(args.out / "released_ppmstereo_vda.npz", **full)
    meta = {"vda_commit": "4f5ae23", "released_commit": "69e9e5e", "torch": torch.__version__,
            "clip": CLIP, "vda_inputs": VDA_INPUTS, "released_tensors": len(manifest)}
    write_manifest(args.manifest, manifest)
    (args.out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    for name in ("upstream_vda.npz", "released_vfm.npz", "released_ppmstereo_vda.npz"):
        print(f"{args.out / name}: {(args.out / name).stat().st_size / 1e3:.0f} kB")


if __name__ == "__main__":
    main()
