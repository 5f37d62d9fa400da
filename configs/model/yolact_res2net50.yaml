# The paper's model: YOLACT with a Res2Net-50 backbone (26w x 4s: hierarchical Conv2d* bottleneck units).
name: yolact_res2net50
input_size: 550
width_multiplier: 1.0
backbone:
  kind: res2net
  layers: [3, 4, 6, 3]
  base_width: 26
  scale: 4
fpn_channels: 256
num_prototypes: 32
