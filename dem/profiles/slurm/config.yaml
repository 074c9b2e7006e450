# SLURM profile for dem/Snakefile (pip install -e '.[slurm]': snakemake-executor-plugin-slurm).
#   snakemake -s dem/Snakefile --profile dem/profiles/slurm --config preset=paper
# Run from the repository root on a login node whose file system the compute nodes share
# (the venv, the repository and work/ must be visible there, and YADE installed on the nodes).
# One YADE per job, single-threaded (-j1: bit-reproducible); specimens, then tests, in order.
# `make cluster-test` runs the tiny preset through this profile (dem/README "On a SLURM cluster",
# where the figures behind these resources are).
executor: slurm
jobs: 40                 # jobs queued or running at once
latency-wait: 60         # s to wait for outputs on a shared file system
# job status from squeue: with sacct (the plugin's default) plugin 2.8.0 takes a job scancel-ed
# ("CANCELLED by UID") for still running and waits for ever; squeue needs MinJobAge >= 120 s
# (SLURM's default: 300 s), else the plugin goes back to sacct (dem/README "On a SLURM cluster")
slurm-status-command: squeue
retries: 2               # a job that failed, was cancelled or ran out of time is resubmitted (it resumes from its checkpoint)
default-resources:
  # minutes per job: every test but one is at most 4.3e5 steps, 2.8 h at 42.5 steps/s (5000
  # spheres, one core); S_3_150kPa (at most 1.4e6 steps, 9.4 h) runs out of time and resumes
  runtime: 360
  mem_mb: 1000           # a whole job measured ~550 MB (YADE 282 MB at 5000 spheres)
  cpus_per_task: 1
  # slurm_partition: "compute"   # set for your cluster
  # slurm_account: "myaccount"
set-resources:
  specimen:
    runtime: 480         # the loose specimen: about 4 h
