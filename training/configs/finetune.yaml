# Fine-tuning the shipped model on a few labelled frames of your own (docs/finetune.md,
# docs/model-card.md "Fine-tuning on real captures"). Measured by the learning curve
# (benchmarks/finetune_curve.py, session 16) on a domain the shipped model never saw (ZED 2
# passive stereo at 1280x720); its values were reasoned and then measured as they are, not
# searched: no other learning rate, budget or freezing was tried.
#
#   graspsel train --config training/configs/finetune.yaml --data data/real --out runs/real \
#       --init "$(python -c 'import graspsel.segmenter as s; print(s.default_weights_path())')" \
#       train.epochs=E
#   graspsel eval --checkpoint runs/real/last.pt --data data/real --split test --json
#
# Stop rule: a fixed budget of images seen, not of epochs, so that a few frames get as many
# steps as many frames do: E = about 725 / (frames // 4 * 4) (the loader drops the last
# incomplete batch), e.g. 91 epochs for 10 frames, 30 for 25, 15 for 50, 5 for 150. 725 is
# what 10 minutes of one thread of this 2-core AMD EPYC gave the curve (1.34 images/s of
# 256x256 crops of metric views, calibrated; 9.3-11.1 minutes per fine-tune measured), inside
# the 20 minutes the issue allows for N <= 50. The default epochs below (30) are for 25
# frames. No early stop: there is no frame to choose on but the test split, so score last.pt
# (best.pt is chosen on the frames it is scored on).
#
# Why each choice:
# - model: the shipped architecture (--init takes the checkpoint's model anyway; the same
#   section lets a from-scratch run of this recipe be compared with it).
# - lr 0.005, a quarter of the from-scratch 0.02 and stage 3's own (the shipped weights' last
#   schedule): high enough to move in a few hundred steps, low enough to keep what the
#   synthetic scenes taught.
#   Warm-up 20 steps: the fresh optimiser's momentum starts at zero on new data.
# - Nothing frozen: the recipe schema has no freezing, and the domain shift lies in the depth
#   and the scale, which the encoders' first stages see; batch norm keeps training (batch 4).
# - View: the metric view at 7 px/cm (data.view), the scale the shipped model was trained at
#   since session 15; a frame-mode fine-tune would move its collars to the camera's own scale
#   and lose what the metric training bought. Measured once at N = 25 (docs/finetune.md):
#   frame mode 76.9 % mIoU and 36/50 trials against 79.3 % and 42/50 in the view. The dataset's meta/ holds the intrinsics `graspsel labelme --camera`
#   wrote, which the view needs.
# - Augmentation: metric-mixed.yaml's (the view fixes the scale, so only the garment's own
#   +-10 % depth spread is drawn: 0.85-1.18); 256x256 crops of the view centred on the outer
#   edge 80 % of the time.
# - Loss: stage 2-3's CE with the synthetic class weights + Dice + Lovász.
model:
  name: bifcnet
  backbone: resnet18_slim
  num_classes: 4
  depth_channels: 1
  kwargs:
    eps: 0.01
    decoder_channels: 128
    decoder_stride: 2
data:
  format: folder
  train_split: train
  val_split: test
  workers: 0
  view: {kind: metric, px_per_cm: 7.0}
train:
  epochs: 30
  batch_size: 4
  lr: 0.005
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 20
  seed: 0
  threads: 1
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 5
  progress: false
augment:
  mode: standard
  scale: [0.85, 1.18]
  crop: [256, 256]
  crop_focus_classes: [1]
  crop_focus_prob: 0.8
  flip: 0.5
  brightness: 0.15
  contrast: 0.2
  saturation: 0.1
  grid_every: 0
loss:
  ce: 1.0
  class_weights: [0.1, 2.34, 1.31, 0.25]
  dice: 1.0
  lovasz: 1.0
eval:
  pad_multiple: 16
  max_frames: 4
