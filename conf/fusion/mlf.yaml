# MLF-VO: two streams sharing every conv/linear weight, private BN per stream, channel exchange
# after the second BN of each residual block (|γ| < threshold -> take the other stream's channel).
name: mlf
# λ3 of L = Lp + λ1 Lgc + λ2 Ls + λ3 Lr (the paper: 2e-5); α is model.loss.alpha
lambda_reg: 2.0e-5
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
  threshold: 0.02          # the paper's CE threshold on |γ|
  exchange: paper          # first half of the channels exchangeable for RGB, second half for depth
