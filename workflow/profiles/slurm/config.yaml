# `python -m lego sweep --executor slurm` (and `make tables EXECUTOR=slurm`): every job is submitted with sbatch
# by snakemake-executor-plugin-slurm, with its rule's resources (threads -> cpus-per-task, mem_mb, runtime in
# minutes, gpu=1 for a training on a GPU preset). The partition and account come from `lego sweep`'s
# --slurm-partition / --slurm-account (or LEGO_SLURM_PARTITION / LEGO_SLURM_ACCOUNT).
executor: slurm
jobs: 100
# The plugin (2.4 and later) reads states from sacct, where a job ended by scancel reads "CANCELLED by 0" and is
# taken for a running one: squeue sees it end (needs MinJobAge >= 120 s, the default is 300).
slurm-status-command: squeue
# The plugin waits 5 s, then 10 s longer after every status check that finds no job finished; `lego sweep` runs
# Snakemake as lego.commands.slurm_engine, which caps that wait at seconds-between-status-checks (the plugin alone
# goes up to 180 s): a job that ended is noticed within about 15 s (one squeue call more).
slurm-init-seconds-before-status-checks: 5
seconds-between-status-checks: 15
latency-wait: 30
