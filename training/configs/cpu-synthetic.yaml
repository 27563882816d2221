# The shipped model's recipe (docs/model-card.md): BiFCNet on synthetic collar scenes, trained
# from scratch on this 2-core CPU in about an hour (1 thread, bfloat16 autocast on AMX CPUs).
#
#   graspsel synth --out data/synth480 --count 300 --seed 2 --size 480 640 \
#       --train-fraction 0.8333333          # train.txt: scenes 0-249, test.txt: 250-299
#   graspsel train --config training/configs/cpu-synthetic.yaml --data data/synth480 \
#       --out runs/cpu-synthetic
#
# Why each choice (measured, docs/model-card.md): the collar's outer edge is ~0.15 % of the
# pixels and ~6 px wide at 480x640, so training runs at the sensor's resolution on 192x192
# crops centred on the outer edge 80 % of the time, and inference on the full frame; the
# stride-2 decoder step draws the thin band from the stems' features; a
# half-width ResNet-18 and a 128-channel decoder train 3x faster than ResNet-18 and fit
# the wheel (<= 25 MB in float16); CE with 1/sqrt(frequency) weights plus Dice, because Dice
# scores a 0.15 % class as much as the background.
model:
  name: bifcnet
  backbone: resnet18_slim
  num_classes: 4
  depth_channels: 1
  kwargs:
    decoder_channels: 128
    decoder_stride: 2
data:
  format: folder
  train_split: train
  # the test split is only watched (eval.max_frames spread frames every eval_every epochs);
  # the shipped weights are the last epoch's (last.pt), not a choice made on test frames
  val_split: test
  workers: 0
train:
  epochs: 90
  batch_size: 4
  lr: 0.02
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 0
  threads: 1
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 5
  progress: false
augment:
  mode: standard
  scale: [0.8, 1.25]
  crop: [192, 192]
  crop_focus_classes: [1]
  crop_focus_prob: 0.8
  flip: 0.5
  brightness: 0.15
  contrast: 0.2
  saturation: 0.1
  grid_every: 8
loss:
  ce: 1.0
  # 1/sqrt(pixel share) of the synthetic training set (background, outer edge, inner edge,
  # cloth: 85.9, 0.15, 0.49, 13.5 %), scaled to a mean of 1 so that CE and Dice weigh alike
  class_weights: [0.1, 2.34, 1.31, 0.25]
  dice: 1.0
eval:
  pad_multiple: 16
  max_frames: 8
