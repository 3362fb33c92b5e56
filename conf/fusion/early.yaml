# Early fusion: one encoder on the concatenated RGB-D pair.
name: early
lambda_reg: 0.0
# what the depth stream sees: predicted (the depth net's disparity) or ground_truth (the data's true
# depth, median-scaled per image to the depth net's, as its disparity: the oracle bound; needs data.train_depth=true)
depth_source: predicted
pose_net:
  _target_: fusionvo.models.build_pose_net
  name: ${fusion.name}
  height: ${data.height}
  width: ${data.width}
  rotation: axisangle
  output_scale: 0.01
  depth_channels: 1
  pretrained: null
  normalize_rgb: true
  antisymmetric: false     # true: (f(a,b) - f(b,a))/2, swapping the frames negates the pose
