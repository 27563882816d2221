# A stage 4 tried in session 8 and NOT shipped (docs/model-card.md): the stage-3 model (the
# shipped weights) fine-tuned for 7 more epochs on 500 scenes: stage 3's 450 and 50 fresh
# scenes of dataset seed 5, the same 256x256 crops and loss, a short second schedule at a
# lower rate; 46 minutes on both cores of this CPU in float32 (no bfloat16 units), 1.3-1.46
# images/s. On 40 fresh validation scenes (dataset seed 6) it scored as the shipped model
# does (mIoU 84.44 against 84.51 %, outer edge 63.35 against 63.79 %), so it was not shipped.
#
#   python benchmarks/experiments.py --data-only --extra-seed 5:50 --workers 2
#       # out/experiments/data/experiments gains train500.txt = train450 + those 50
#   graspsel train --config training/configs/cpu-synthetic-stage4.yaml \
#       --data out/experiments/data/experiments \
#       --init python/graspsel/weights/bifcnet-synthetic.pt --out runs/cpu-synthetic-stage4
#
# Why it was tried: stage 3's gain came with new scenes (after stage 2 the model scored 67.7 %
# outer-edge IoU on its own training frames against 58.7 % on held-out ones); fresh scenes
# again, with a restart of the rate, was the cheapest lever left on a CPU. 50 scenes and 7
# epochs were what one session could generate and train; it did not move the held-out scores.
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
  train_split: train500
  # watched only; the shipped weights are the last epoch's (last.pt)
  val_split: test
  workers: 0
train:
  epochs: 7
  batch_size: 4
  lr: 0.003
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 3
  threads: 2
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 4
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
