# Lite Res2Net YOLACT for real time on a CPU: width x0.25, 1-1-2-1 blocks, 320 px input, one protonet conv before upsampling;
# GroupNorm in the FPN, head and protonet, because it is trained from scratch (the prototypes learn; see head_norm).
name: yolact_res2net_lite
input_size: 320
width_multiplier: 0.25
backbone:
  kind: res2net
  layers: [1, 1, 2, 1]
  base_width: 26
  scale: 4
fpn_channels: 256
num_prototypes: 32
proto_convs: 1
head_norm: group
