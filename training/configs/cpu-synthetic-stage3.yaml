# Stage 3 of the shipped model's recipe (docs/model-card.md): the stage-2 model
# (cpu-synthetic-stage2.yaml) fine-tuned for 30 more epochs on 450 scenes (the 250 of stage 1
# and 2 plus 200 of dataset seed 3) with 256x256 crops, on this 2-core CPU in about 70 minutes
# (1 thread, bf16).
#
#   python benchmarks/experiments.py --data-only    # links out/experiments/data/experiments:
#       train450.txt = out/data/synth480v2's 250 training scenes + 200 scenes of dataset seed 3
#   graspsel train --config training/configs/cpu-synthetic-stage3.yaml \
#       --data out/experiments/data/experiments \
#       --init runs/cpu-synthetic-stage2/last.pt --out runs/cpu-synthetic-stage3
#
# Why: after stage 2 the outer edge's IoU is ~59 % on held-out scenes and most of its errors
# are one-pixel boundary offsets; more scenes (the shapes of collars and folds) and a larger
# crop (more of the collar in view around each edge pixel) are the two cheap levers left on a
# CPU.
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
  train_split: train450
  # watched only; the shipped weights are the last epoch's (last.pt)
  val_split: test
  workers: 0
train:
  epochs: 30
  batch_size: 4
  lr: 0.005
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 2
  threads: 1
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 5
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
