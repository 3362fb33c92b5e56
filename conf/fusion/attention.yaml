# Cross-attention fusion: the RGB feature map attends to the depth feature map (fusionvo.models.attention),
# a plug-in built on the public pose-net contract (docs/extending.md); its depth path starts closed.
name: attention
lambda_reg: 0.0
# what the depth stream sees: predicted (the depth net's disparity) or ground_truth (the oracle; needs data.train_depth=true)
depth_source: predicted
pose_net:
  _target_: fusionvo.models.attention.CrossAttentionPose
  height: ${data.height}
  width: ${data.width}
  rotation: axisangle
  output_scale: 0.01
  depth_channels: 1
  pretrained: null
  normalize_rgb: true
  antisymmetric: false     # true: (f(a,b) - f(b,a))/2, swapping the frames negates the pose
  heads: 4                 # attention heads over the 1/32 feature maps
  dim: 128                 # width of the queries, keys and values
