# The recipe of the paper's ablation rows (benchmarks/experiments.py, docs/experiments.md): the
# shipped model's recipe (cpu-synthetic.yaml, as the lead ran it in session 3) on fewer images
# with the paper's epochs, so that a row differs from the shipped model only in what its table
# varies. The runner sets, per row: data.train_split (train150 / train450), --augment
# (adversarial / none), model.name (bifcnet / stacking / deeplabv3plus_rgb, with
# data.modality=none for RGB only) and, for 450 images, train.epochs=20 (the paper's "fair
# comparison": 150 images x 60 epochs = 450 x 20 = 9000 images seen).
#
#   python benchmarks/experiments.py --rows III IV --train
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
  train_split: train150
  val_split: test
  workers: 0
train:
  epochs: 60
  batch_size: 4
  lr: 0.02
  momentum: 0.9
  weight_decay: 1.0e-4
  poly_power: 0.9
  warmup_iters: 50
  seed: 0
  # Both cores and the NHWC layout (docs/training.md): 1.8 images/s for the RGB-only row here
  # against 0.9 with one thread beside other work (session 10); the runs before then used one
  # thread and NCHW.
  threads: 2
  channels_last: true
  amp_cpu: auto  # bfloat16 where the CPU has AMX or AVX-512 BF16, else float32
  eval_every: 5
  progress: false
augment:
  mode: adversarial
  scale: [0.8, 1.25]
  crop: [192, 192]
  crop_focus_classes: [1]
  crop_focus_prob: 0.8
  flip: 0.5
  brightness: 0.15
  contrast: 0.2
  saturation: 0.1
  grid_every: 10
loss:
  ce: 1.0
  class_weights: [0.1, 2.34, 1.31, 0.25]
  dice: 1.0
eval:
  pad_multiple: 16
  max_frames: 8
