# The paper's clothing run (SPEC §6): BiFCNet with two ResNet-101 encoders, 750x750 inputs,
# 150 training / 200 test frames (the dataset's train.txt / test.txt), 60 epochs, SGD with
# momentum and a poly schedule, the adversarial augmentation. A GPU run:
#   graspsel train --config training/configs/paper-clothing.yaml --data DATA --out RUN \
#       model.weights_path=/path/to/resnet101-imagenet.pth
# The paper does not state batch size, learning rate or weight decay; these are DeepLab V3+'s
# usual values (docs/training.md).
model:
  name: bifcnet
  backbone: resnet101
  num_classes: 4
  depth_channels: 1
  weights_path: null        # a local torchvision ImageNet .pth; nothing is downloaded
data:
  format: folder
  modality: depth
  train_split: train
  val_split: test
  workers: 4
train:
  epochs: 60
  batch_size: 8
  lr: 0.01
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  amp: true
  sync_bn: true             # used when several GPUs train together
  seed: 0
augment:
  mode: adversarial
  scale: [0.5, 2.0]
  crop: [750, 750]
  crop_focus_classes: [1, 2]
  crop_focus_prob: 0.0      # the paper crops uniformly
  flip: 0.5
  adversarial:
    path_probs: [0.25, 0.5, 0.25]
  teacher_decay: 0.999
loss:
  ce: 1.0
  class_weights: null       # the paper's plain cross-entropy
