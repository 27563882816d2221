# The paper's NYUDv2 run (SPEC §6-7): 40 classes (void ignored), HHA depth, 795 / 654 frames,
# 300 epochs, BiFCNet with two ResNet-101 encoders. A GPU run:
#   graspsel train --config training/configs/paper-nyudv2.yaml --data NYUDV2 --out RUN \
#       model.weights_path=/path/to/resnet101-imagenet.pth
# Batch size, learning rate and crop are not stated in the paper; these are common NYUDv2
# settings (docs/training.md).
model:
  name: bifcnet
  backbone: resnet101
  num_classes: 40
  depth_channels: 3
  weights_path: null
data:
  format: nyudv2            # graspsel.data.nyu: RGB/, HHA/ (or Depth/), Label/, train.txt, test.txt
  modality: hha
  train_split: train
  val_split: test
  workers: 4
train:
  epochs: 300
  batch_size: 8
  lr: 0.01
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  amp: true
  sync_bn: true
  seed: 0
augment:
  mode: adversarial
  scale: [0.5, 2.0]
  crop: [480, 640]
  crop_focus_classes: []
  crop_focus_prob: 0.0
  flip: 0.5
  adversarial:
    path_probs: [0.25, 0.5, 0.25]
  teacher_decay: 0.999
loss:
  ce: 1.0
  class_weights: null
eval:
  pad_multiple: 16
