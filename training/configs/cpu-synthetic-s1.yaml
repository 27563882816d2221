# A variant of stage 2 of the shipped model's recipe (cpu-synthetic-stage2.yaml) with a
# full-resolution decoder step: measured in session 4 and NOT shipped: it scored like the
# stride-2 stage 2 and placed fewer grasps on the true outer edge (docs/model-card.md).
#
#   graspsel train --config training/configs/cpu-synthetic-s1.yaml --data data/synth480 \
#       --init runs/cpu-synthetic/last.pt --out runs/cpu-synthetic-s1
#
# Why: the collar's outer edge is 3-4 px wide at 480x640 and stage 1 reaches ~53 % IoU on it,
# most of the error one pixel either side of the band. decoder_stride 1 adds a correction from
# the input image at full resolution to the stride-2 logits (models/decoder.py); its
# classifier starts at zero, so the grown model starts out as the stage-1 model and
# init_strict false copies stage 1's tensors into it by name. Lovász-softmax optimises the
# IoU itself, the recommended use of it being a fine-tune after a cross-entropy stage.
model:
  name: bifcnet
  backbone: resnet18_slim
  num_classes: 4
  depth_channels: 1
  kwargs:
    decoder_channels: 128
    decoder_stride: 1
data:
  format: folder
  train_split: train
  # watched only; the shipped weights are the last epoch's (last.pt)
  val_split: test
  workers: 0
train:
  epochs: 75
  batch_size: 4
  lr: 0.01
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 1
  threads: 1
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 5
  progress: false
  init_strict: false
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
  class_weights: [0.1, 2.34, 1.31, 0.25]
  dice: 1.0
  lovasz: 1.0
eval:
  pad_multiple: 16
  max_frames: 8
