"""A released network's rule-made weights, converted for ours as a user would, for the equivalence tests."""

import subprocess
import sys
from pathlib import Path

import torch

from ppmstereo.model_loading import build_model_from_checkpoint
from ppmstereo.convert.api import ARCHS
from ppmstereo.convert.rule_weights import save_rule_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def converted_model(arch: str, seed: int, tmp: Path) -> torch.nn.Module:
    """The rule's weights (``seed``) as a released-format file, converted by ``scripts/convert_checkpoint.py``
    and loaded with ``build_model_from_checkpoint``; eval mode."""
    src = save_rule_checkpoint(ARCHS[arch].load_manifest(), tmp / "released.pth", seed=seed)
    out = tmp / "converted.pt"
    subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "convert_checkpoint.py"), "--arch", arch, "--src", str(src),
         "--out", str(out)], check=True, cwd=ROOT, capture_output=True,
    )
    src.unlink()  # 270 MB for PPMStereo
    model, _ = build_model_from_checkpoint(out)
    return model.eval()
