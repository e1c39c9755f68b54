# DynamicStereo on Dynamic Replica + SceneFlow (the released dynamic_stereo_dr_sf.pth setting):
# dynamicstereo_sceneflow.yaml on the mixture of configs/data/dr_sceneflow.yaml.
#   torchrun --standalone --nproc_per_node 1 train.py --config configs/train/dynamicstereo_dr_sceneflow.yaml
base: [dynamicstereo_sceneflow.yaml, ../data/dr_sceneflow.yaml]

run:
  name: dynamicstereo_dr_sceneflow

data:
  augment:
    crop_size: [384, 512]  # DynamicStereo's crop (the data preset's base would reset it)
