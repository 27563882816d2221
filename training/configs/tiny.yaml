# A few steps on tiny images: the recipe the tests train with (tests/test_train.py).
model:
  name: bifcnet
  backbone: resnet18_slim
  num_classes: 4
  kwargs: {decoder_channels: 32}
data:
  format: folder
  workers: 0
train:
  epochs: 2
  batch_size: 2
  lr: 0.01
  seed: 0
  deterministic: true
  threads: 1
  progress: false
augment:
  mode: standard
  scale: [0.75, 1.25]
  crop: [32, 32]
  crop_focus_classes: [1, 2]
  crop_focus_prob: 0.5
  flip: 0.5
  grid_every: 1
loss:
  ce: 1.0
  class_weights: inverse_sqrt_frequency
eval:
  pad_multiple: 16
