# The held-out drives (synthetic_generator/heldout.yaml) as a data config: fusionvo.heldout generates
# them into their own `root` on first use (apart from the training set) and runs a checkpoint over
# every one. Its test split is the drives; it has no training or validation sequences.
defaults:
  - synthetic
  - override synthetic_generator@synthetic: heldout
  - _self_

root: ${paths.data_dir}/synthetic_heldout_${.synthetic.height}x${.synthetic.width}
