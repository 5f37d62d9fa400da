# YOLACT baseline (Bolya et al. 2019, ResNet-50-FPN, 550x550); anchors, head and losses as published.
name: yolact_r50
input_size: 550
width_multiplier: 1.0
backbone:
  kind: resnet
  layers: [3, 4, 6, 3]
fpn_channels: 256
num_prototypes: 32
