# RGB only: one ResNet-18 on the 6-channel RGB pair (the paper's "RGB" row).
name: rgb
# λ3 of the channel-exchange regulariser: only the mlf net has exchangeable BN scales.
lambda_reg: 0.0
# what the depth stream sees: predicted (the depth net's disparity) or ground_truth (the data's true
# depth, median-scaled per image to the depth net's, as its disparity: the oracle bound; needs data.train_depth=true)
depth_source: predicted
pose_net:
  _target_: fusionvo.models.build_pose_net
  name: ${fusion.name}
  height: ${data.height}
  width: ${data.width}
  rotation: axisangle      # or euler (the authors' release)
  output_scale: 0.01
  depth_channels: 1
  pretrained: null         # local torchvision resnet18 .pth, never downloaded
  normalize_rgb: true      # (x - 0.45) / 0.225; false: [0, 1] as the authors; per_pair: each pair by its own mean/std
  antisymmetric: false     # true: (f(a,b) - f(b,a))/2, swapping the frames negates the pose
