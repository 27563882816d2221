# A stage 5 tried in session 9 (docs/model-card.md): the stage-3 model (the shipped weights)
# fine-tuned for 10 more epochs on 700 scenes: stage 4's 500 and 200 fresh scenes of dataset
# seed 7, with stage 3's 256x256 crops and loss and stage 4's lower rate; sized for one CPU
# session (both cores, float32, NHWC: about 75 minutes at ~1.67 images/s).
#
#   python benchmarks/experiments.py --data-only --extra-seed 5:50 --extra-seed 7:200 --workers 2
#       # out/experiments/data/experiments gains train700.txt = train500 + those 200
#   graspsel train --config training/configs/cpu-synthetic-stage5.yaml \
#       --data out/experiments/data/experiments \
#       --init python/graspsel/weights/bifcnet-synthetic.pt --out runs/cpu-synthetic-stage5
#
# Why: on 40 of its own training frames the shipped model scores 67.6 % outer-edge IoU and
# 86.2 % mIoU, against 63.8 / 84.5 on 40 fresh scenes (session 9): that gap is what more scenes
# can close (even on its training frames the outer edge stays under 70 %). Stage 3's gain came
# with 200 new scenes, stage 4's 50 gave
# nothing. This stage tests 250 new scenes (2x stage 4's images seen).
# As run in session 9: started with 12 epochs and NCHW; resumed after epoch 1 with
# train.channels_last=true and after epoch 2 with train.epochs=10 (what this file says), to fit
# the session.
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
  train_split: train700
  # watched only; the shipped weights are the last epoch's (last.pt)
  val_split: test
  workers: 0
train:
  epochs: 10
  batch_size: 4
  lr: 0.003
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 5
  threads: 2
  channels_last: true  # NHWC (docs/training.md)
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 6
  progress: false
augment:
  mode: standard
  scale: [0.8, 1.25]
  crop: [256, 256]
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
