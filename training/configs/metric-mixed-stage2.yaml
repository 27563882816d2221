# Stage 2 of the metric-view model (issue 24, item 3): the stage-1 run (metric-mixed.yaml,
# the model shipped since session 15) trained on for a second poly schedule at half the
# learning rate, on 800 mixed scenes (the stage-1 dataset extended by 200 scenes of the same
# seed; 776 train, 24 test), the same view, crops, augmentation and loss.
#
#   graspsel synth --out data/mixed --count 800 --seed 24 --sensor mixed --workers 2 \
#       --train-fraction 0.97 --extend      # on the stage-1 folder: 200 scenes more, ~6 min
#   graspsel train --config training/configs/metric-mixed-stage2.yaml --data data/mixed \
#       --init runs/metric-mixed/last.pt --out runs/metric-mixed-stage2
#   graspsel train --config training/configs/metric-mixed-stage2.yaml --data data/mixed \
#       --resume runs/metric-mixed-stage2/last.pt --out runs/metric-mixed-stage2  # after a stop
#
# Why: stage 1's training loss was still falling at its last epoch (0.57 -> 0.54 over epochs
# 8-10) and its watched mIoU rising (79.4 -> 79.9 %), so it stopped short, not converged; the
# shipped 480x640 model gained most from the same kind of second schedule (stage 2 of
# cpu-synthetic, docs/model-card.md). 200 new scenes give more garments and drapes rather than
# more passes over the same 570. Sizing: 194 batches an epoch at about 3.1 s on one thread of
# the 2-core AMD EPYC (stage 1's rate), about 10 minutes; 9 epochs fit a session beside its
# other work on the second core. The checkpoint records data.view, so Segmenter runs it in
# metric mode.
#
# Result (session 17; docs/cross-sensor.md, docs/model-card.md): 9 epochs in 1 h 48 min; on the
# 30 held-out scenes a mode, mIoU +1.3 to +2.0 points on every mode (mean 83.2 against 81.6 %),
# outer edge +2.0 to +3.1, but 128 of 150 trials against stage 1's 132 (p = 0.42): one past the
# shipping rule's tolerance, so it was not shipped.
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
  # watched only (the metric views of 8 test frames); judge on held-out scenes at each
  # preset's own resolution with Segmenter in metric mode
  val_split: test
  workers: 0
  view: {kind: metric, px_per_cm: 7.0}
train:
  epochs: 9
  batch_size: 4
  lr: 0.0025
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 12
  threads: 1
  channels_last: true  # NHWC (docs/training.md)
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 3
  progress: false
augment:
  mode: standard
  # the garment's distance z is one number for the whole garment: its folds lie +-10 % nearer
  # or farther, and the rule's z may be off by as much, so the model sees that much spread
  scale: [0.85, 1.18]
  crop: [256, 256]
  crop_focus_classes: [1]
  crop_focus_prob: 0.8
  flip: 0.5
  brightness: 0.15
  contrast: 0.2
  saturation: 0.1
  grid_every: 4
loss:
  ce: 1.0
  class_weights: [0.1, 2.34, 1.31, 0.25]
  dice: 1.0
  lovasz: 1.0
eval:
  pad_multiple: 16
  max_frames: 8
