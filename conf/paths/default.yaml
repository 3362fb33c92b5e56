# Where things live: below the directory fusionvo.train is started in
# (set FUSIONVO_ROOT to pin them elsewhere).
root_dir: ${oc.env:FUSIONVO_ROOT,${launch_dir:}}
# Datasets (the synthetic set is generated here on first use).
data_dir: ${paths.root_dir}/data
# Every run directory is created below this one (see hydra/default.yaml).
log_dir: ${paths.root_dir}/logs
# The current run directory: Hydra's output dir (one per job in a multirun).
output_dir: ${hydra:runtime.output_dir}
