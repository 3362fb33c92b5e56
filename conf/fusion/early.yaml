# Early fusion: one encoder on the concatenated RGB-D pair.
name: early
lambda_reg: 0.0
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
