# A SLURM cluster through submitit: `torchbr -m hydra/launcher=slurm hydra.launcher.partition=NAME ...`.
# Each job is one Hydra job (one β-grid chunk × σ² × controller); set sweep.chunks to split grids.
defaults:
  - submitit_slurm

partition: null
timeout_min: 120
cpus_per_task: 1
tasks_per_node: 1
mem_gb: 8
nodes: 1
array_parallelism: 64
setup:
  - export OMP_NUM_THREADS=1
