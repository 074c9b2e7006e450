# Workflow profile of dem/Snakefile, picked up automatically (snakemake searches
# profiles/default beside the Snakefile); a --profile (e.g. dem/profiles/slurm) adds to it.
# Content changes (test definition, preset, DEM numerics, YADE scripts) reach the DAG as the
# mtime of work/dem/P/inputs/*.json, so mtime alone decides what reruns: editing a rule's
# code or the Snakefile itself never reruns hours of DEM.
rerun-triggers: [mtime]
# a run killed mid-way leaves its outputs marked incomplete: rerun them (they resume from
# the checkpoints, which are not outputs)
rerun-incomplete: true
keep-going: true
