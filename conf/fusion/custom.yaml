# A pose net from your own package: fusion=custom fusion.pose_net._target_=my_package.MyFusion
# (the contract: docs/extending.md). fusion.name is the row label of metrics.json and the report.
name: custom
lambda_reg: 0.0            # λ3: weights the net's exchangeable_bn_scales() regulariser, if it has one
depth_source: predicted
pose_net:
  _target_: ???
  height: ${data.height}
  width: ${data.width}
  rotation: axisangle
  output_scale: 0.01
  depth_channels: 1
  pretrained: null
  normalize_rgb: true
  antisymmetric: false
