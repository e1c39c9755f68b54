# PPMStereo_VDA, the paper's best row (Table 1, bold in both training settings): the released
# PPMStereo network (ppmstereo_official.yaml, every layer and semantic) with its feature encoder
# replaced by the release's MultiLevelEncoder_VFM, fed by frozen Video Depth Anything Small
# (ViT-S) taps (ppmstereo/encoder/vda_fpn.py; docs/paper_vs_code.md for the readings). No checkpoint
# is published: it is trained from scratch (configs/train/ppmstereo_vda_sceneflow.yaml and
# ppmstereo_vda_dr_sceneflow.yaml), which needs the official VDA-S file as a local path:
#   model.encoder.vda.weights=/path/to/video_depth_anything_vits.pth
# Without weights the preset builds and runs a forward (random VDA, reported as missing); training refuses.
base: [ppmstereo_official.yaml]
model:
  encoder:
    kind: vda_fpn
    vda:
      weights: null
      taps: rn            # reading A (layer1..4_rn); paths = reading B (path_2..4, layer4_rn)
      normalize: none     # as released: the [-1, 1] images, no ImageNet normalisation
