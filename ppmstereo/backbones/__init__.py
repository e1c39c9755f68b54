"""Frozen backbones from other projects, one name per network, ported as our own code: ConvNeXt-V2-Tiny
(``convnext_v2.py``: PPMStereo's context, with its FPN) and Video Depth Anything Small (``vda/``: its
DINOv2 ViT-S, temporal modules, temporal DPT head, the model and its weight loader). The stereo
feature encoders that read them live in ``ppmstereo/encoder/``. Submodules are imported where used.
"""
