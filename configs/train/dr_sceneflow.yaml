# The paper's Dynamic Replica + SceneFlow recipe: identical to sceneflow.yaml (paper model,
# 320x512 crops, 5-frame clips, 180k steps, lr 3e-4, bf16, DynamicStereo's loss decay and
# eraser; global batch 16 = 8 GPUs x 2) on the mixture of configs/data/dr_sceneflow.yaml. Launch as described in sceneflow.yaml:
#   torchrun --standalone --nproc_per_node 8 train.py --config configs/train/dr_sceneflow.yaml
base: [sceneflow.yaml, ../data/dr_sceneflow.yaml]

run:
  name: ppmstereo_dr_sceneflow
