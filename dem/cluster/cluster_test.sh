#!/usr/bin/env bash
# make cluster-test: the tiny preset's campaign slice through dem/profiles/slurm on a one-node
# SLURM cluster started here (dem/cluster/onenode.sh), checked against the same slice run locally.
#
# Slice: specimen loose -> H_0-10_1 -> C_10-0_6, and the finalize of both tables (the preset's
# steady and phase tables need every test). Three working folders under work/cluster/, each
# with a copy of campaign.toml:
#   local/    snakemake --cores 1 (no SLURM), in the background during the SLURM run
#   onslurm/  snakemake --profile dem/profiles/slurm: the specimen and both tests are SLURM jobs
#   fault/    onslurm's specimen copied in; H_0-10_1 submitted, its job scancel-ed once it has
#             written a checkpoint (run with --retries 0, so that it fails), then snakemake again
# Passes when onslurm's specimen and both tables equal local's byte for byte, the faulted run
# failed naming the job's log and leaving no table, its rerun resumed from the checkpoint and
# its table equals local's, and sacct lists the jobs; the last line counts the checks. Daemons
# are stopped on any exit.
set -euo pipefail
ROOT=$(cd "${BASH_SOURCE[0]%/*}/../.." && pwd)
source "$ROOT/dem/cluster/onenode.sh"
missing=$(cluster_missing_tools)
if [[ -n $missing ]]; then
    echo "cluster-test: not on PATH: ${missing% } (make cluster-test installs slurm-wlm, slurmdbd, munge and mariadb-server)" >&2
    exit 2
fi
SNAKEMAKE=$ROOT/.venv/bin/snakemake
if ! "$ROOT/.venv/bin/python" -c 'import snakemake_executor_plugin_slurm' 2>/dev/null; then
    echo "cluster-test: snakemake-executor-plugin-slurm not in $ROOT/.venv (make cluster-test installs the slurm extra)" >&2
    exit 2
fi

OUT=$ROOT/work/cluster
P=work/dem/tiny
D=data/dem/tiny
TARGETS=("$D/H_0-10_1.csv" "$D/C_10-0_6.csv")
STARTED=()
T0=$SECONDS
PASSED=0

say() { echo "cluster-test: [$((SECONDS - T0)) s] $*" >&2; }
fail() { echo "cluster-test: FAILED: $*" >&2; exit 1; }
pass() { PASSED=$((PASSED + 1)); say "ok: $*"; }

cleanup() {
    # interrupt the snakemakes still running (their process groups: a SLURM one cancels its
    # jobs, a local one stops its YADE), then the cluster
    local p i
    for p in "${STARTED[@]}"; do
        kill -0 "$p" 2>/dev/null || continue
        kill -INT -- "-$p" 2>/dev/null || true
        for ((i = 0; i < 60; i++)); do kill -0 "$p" 2>/dev/null || break; sleep 1; done
        kill -KILL -- "-$p" 2>/dev/null || true
    done
    cluster_stop
}
trap cleanup EXIT
trap 'exit 130' INT TERM

tree() {
    # a fresh working folder $OUT/$1 with a copy of campaign.toml
    rm -rf "${OUT:?}/$1"
    mkdir -p "$OUT/$1"
    cp "$ROOT/campaign.toml" "$OUT/$1/"
}

start() {
    # start FOLDER ARGS...: dem/Snakefile on the tiny preset in FOLDER, in the background in a
    # process group of its own (pid $!), output to FOLDER.log
    local dir=$OUT/$1
    shift
    (cd "$dir" && exec setsid "$SNAKEMAKE" -s "$ROOT/dem/Snakefile" "$@" \
        --config preset=tiny campaign="$dir/campaign.toml" >"$dir.log" 2>&1) &
    STARTED+=("$!")
}

same() {
    # same FILE A B: FILE is byte-equal in folders A and B
    cmp -s "$OUT/$2/$1" "$OUT/$3/$1" || fail "$1 differs between $2/ and $3/ (or is missing)"
    pass "$1: $2/ = $3/ byte for byte"
}

say "starting a one-node SLURM cluster in work/cluster/slurm"
cluster_start "$OUT/slurm"
sinfo >&2
say "node $CLUSTER_NODE idle (accounting: slurmdbd on MariaDB)"

tree local
tree onslurm
start local "${TARGETS[@]}" --cores 1
local_pid=$!
say "local slice started; the SLURM slice through dem/profiles/slurm"
start onslurm "${TARGETS[@]}" --profile "$ROOT/dem/profiles/slurm"
wait $! || fail "the SLURM run failed (work/cluster/onslurm.log)"
say "SLURM slice done; waiting for the local one"
wait "$local_pid" || fail "the local run failed (work/cluster/local.log)"
for f in "$P/specimens/loose.spherepack.txt" "${TARGETS[@]}"; do same "$f" onslurm local; done

say "fault: H_0-10_1 on SLURM from onslurm's specimen, its job cancelled after a checkpoint"
tree fault
mkdir -p "$OUT/fault/$P"
cp -a "$OUT/onslurm/$P/specimens" "$OUT/onslurm/$P/inputs" "$OUT/fault/$P/"   # mtimes kept: up to date
ckpt=$OUT/fault/$P/runs/H_0-10_1/checkpoints/state.yade.gz
start fault "$D/H_0-10_1.csv" --profile "$ROOT/dem/profiles/slurm" --retries 0
pid=$!
until [[ -f $ckpt ]]; do
    kill -0 "$pid" 2>/dev/null || fail "the fault run ended before a checkpoint (work/cluster/fault.log)"
    sleep 1
done
job=$(squeue -h -o '%i %k' | awk '$2 ~ /H_0-10_1/ {print $1}')
[[ -n $job ]] || fail "no SLURM job of H_0-10_1 in squeue"
scancel "$job"
say "checkpoint written; scancel $job"
if wait "$pid"; then fail "snakemake did not report the cancelled job $job"; fi
cp "$OUT/fault.log" "$OUT/fault-cancelled.log"
joblog=$(grep -A12 '^Error in rule stage:' "$OUT/fault.log" | grep -o "[^ ]*/$job\.log" | head -1)
[[ -n $joblog && -f $joblog ]] || fail "snakemake's error does not name job $job's log (work/cluster/fault-cancelled.log)"
pass "snakemake failed, its error naming ${joblog#"$OUT/"}"
[[ ! -e $OUT/fault/$D/H_0-10_1.csv ]] || fail "a table was written by the cancelled run"
pass "no table after the cancelled job; running snakemake again"
start fault "$D/H_0-10_1.csv" --profile "$ROOT/dem/profiles/slurm"
wait $! || fail "the resumed run failed (work/cluster/fault.log)"
grep -q '"resumed": true' "$OUT/fault/$P/runs/H_0-10_1/meta.json" || fail "the rerun did not resume from the checkpoint"
pass "the resubmitted job resumed from the checkpoint"
same "$D/H_0-10_1.csv" fault local

sacct -X -P -o JobID,Comment,State,Elapsed,WorkDir >"$OUT/sacct.txt"
sacct -P -o JobID,State,Elapsed,MaxRSS >"$OUT/sacct-steps.txt"
jobs_of() {
    # the comments (rule_RULE_wildcards_W) of the jobs run from folder $1 whose state starts with $2
    awk -F'|' -v d="$OUT/$1" -v s="$2" '$5 == d && index($3, s) == 1 {print $2}' "$OUT/sacct.txt" | sort | tr '\n' ' '
}
[[ $(jobs_of onslurm COMPLETED) == "rule_specimen_wildcards_loose rule_stage_wildcards_C_10-0_6 rule_stage_wildcards_H_0-10_1 " ]] ||
    fail "sacct: onslurm's jobs are not the specimen and the two tests, completed (work/cluster/sacct.txt)"
[[ $(jobs_of fault CANCELLED) == "rule_stage_wildcards_H_0-10_1 " && $(jobs_of fault COMPLETED) == "rule_stage_wildcards_H_0-10_1 " ]] ||
    fail "sacct: fault's jobs are not H_0-10_1 cancelled, then completed (work/cluster/sacct.txt)"
pass "sacct: every YADE run was a SLURM job (work/cluster/sacct.txt)"
sed 's/|/  /g' "$OUT/sacct.txt" >&2
say "memory per job: work/cluster/sacct-steps.txt (MaxRSS) and work/cluster/onslurm/$P/logs/*.benchmark.tsv"
echo "cluster-test: $PASSED passed, 0 failed"
