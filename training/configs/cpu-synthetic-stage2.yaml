# Stage 2 of the shipped model's recipe (docs/model-card.md): the stage-1 model
# (cpu-synthetic.yaml) fine-tuned for 75 more epochs with a Lovász term, on the same data and
# crops, on this 2-core CPU in about 55 minutes (1 thread, bf16).
#
#   graspsel train --config training/configs/cpu-synthetic-stage2.yaml --data data/synth480 \
#       --init runs/cpu-synthetic/last.pt --out runs/cpu-synthetic-stage2
#
# Why: stage 1 reaches ~53 % IoU on the 3-4 px outer edge with its training loss still
# falling; a second poly schedule at half the learning rate, with Lovász-softmax (which
# optimises the IoU itself, best used as a fine-tune after a cross-entropy stage) added to
# CE + Dice, took it to ~59 %. --init takes the model from the checkpoint (the section below
# only documents it). The same recipe with decoder_stride 1 (cpu-synthetic-s1.yaml, a
# full-resolution step) scored alike and placed fewer grasps on the true outer edge, so the
# shipped model keeps stride 2 (docs/model-card.md).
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
