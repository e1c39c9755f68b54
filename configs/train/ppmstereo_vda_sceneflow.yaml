# PPMStereo_VDA (Table 1's bold row, SF setting) trained from scratch with the paper's SceneFlow
# recipe (sceneflow.yaml: 320x512 crops, 5-frame clips, N = 10, 180k steps, global batch 16) on
# the released network with the frozen Video Depth Anything Small features (ppmstereo_vda.yaml).
# Two local files are needed (nothing is downloaded; training refuses without them):
#   torchrun --standalone --nproc_per_node 8 train.py --config configs/train/ppmstereo_vda_sceneflow.yaml \
#     model.encoder.vda.weights=/path/to/video_depth_anything_vits.pth \
#     model.context.weights=/path/to/convnextv2_tiny_22k_384_ema.pt
base: [sceneflow.yaml, ../model/ppmstereo_vda.yaml]

run:
  name: ppmstereo_vda_sceneflow
