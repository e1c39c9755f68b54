# PPMStereo_VDA, DR + SF setting (Table 1's bold row): dr_sceneflow.yaml's recipe and mixture on
# ppmstereo_vda.yaml; the same two local weight files as ppmstereo_vda_sceneflow.yaml:
#   torchrun --standalone --nproc_per_node 8 train.py --config configs/train/ppmstereo_vda_dr_sceneflow.yaml \
#     model.encoder.vda.weights=/path/to/video_depth_anything_vits.pth \
#     model.context.weights=/path/to/convnextv2_tiny_22k_384_ema.pt
base: [dr_sceneflow.yaml, ../model/ppmstereo_vda.yaml]

run:
  name: ppmstereo_vda_dr_sceneflow
