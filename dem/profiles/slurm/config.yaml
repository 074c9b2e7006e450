# SLURM profile for dem/Snakefile (pip install -e '.[slurm]': snakemake-executor-plugin-slurm).
#   snakemake -s dem/Snakefile --profile dem/profiles/slurm --config preset=paper
# Run from the repository root on a login node whose file system the compute nodes share
# (the venv, the repository and work/ must be visible there, and YADE installed on the nodes).
# One YADE per job, single-threaded (-j1: bit-reproducible); specimens, then tests, in order.
executor: slurm
jobs: 40                 # jobs queued or running at once
latency-wait: 60         # s to wait for outputs on a shared file system
retries: 1               # a job killed by the scheduler is resubmitted once (it resumes from its checkpoint)
default-resources:
  runtime: 360           # minutes per job (the slowest paper test, 3/s to J_e = 1, is about 7e5 steps)
  mem_mb: 2000
  cpus_per_task: 1
  # slurm_partition: "compute"   # set for your cluster
  # slurm_account: "myaccount"
set-resources:
  specimen:
    runtime: 480
