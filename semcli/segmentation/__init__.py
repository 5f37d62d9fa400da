"""Instance segmentation for semcli: YOLACT with a ResNet or Res2Net backbone, its data, training and evaluation."""
