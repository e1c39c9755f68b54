"""Video Depth Anything Small (NOTICE): ``vit.py`` (DINOv2 ViT-S/14), ``temporal.py`` (the
temporal modules), ``dpt.py`` (the temporal DPT head), ``model.py`` (the network and its taps),
``weights.py`` (the official file, strictly). Read by ``ppmstereo/encoder/vda_fpn.py``
(PPMStereo_VDA's feature encoder).
"""
