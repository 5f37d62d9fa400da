# Lite ResNet YOLACT: the baseline to yolact_res2net_lite at an equal parameter budget (plain 3x3 bottlenecks,
# 1-1-2-1 blocks, 320 px input, one protonet conv); width x0.245 (stages 16-32-64-124) gives 0.98 M parameters.
name: yolact_resnet_lite
input_size: 320
width_multiplier: 0.245
backbone:
  kind: resnet
  layers: [1, 1, 2, 1]
fpn_channels: 256
num_prototypes: 32
proto_convs: 1
head_norm: group
