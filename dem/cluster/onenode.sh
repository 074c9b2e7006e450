# A one-node SLURM cluster on this host, all of its state in one scratch folder (sourced).
#
#   source dem/cluster/onenode.sh; cluster_start DIR; ...; cluster_stop
#
# cluster_start writes DIR/slurm.conf (this host, its CPUs and memory as `slurmd -C` reads
# them, one partition), DIR/slurmdbd.conf and a munge key, and starts munged, MariaDB (a
# database of its own in DIR/db), slurmdbd (sacct's accounting), slurmctld and slurmd, each
# in the foreground of a background job whose pid goes to DIR/pids/; it returns once sinfo
# shows the node idle. Ports are free ones picked at start. cluster_stop cancels the jobs
# left, then stops the daemons by those pids, last started first. A folder left by an earlier
# run is wiped first (its daemons, if still up, stopped by their pid files). A daemon not up
# within CLUSTER_TIMEOUT seconds (default 60) gives one line on stderr and status 1.

CLUSTER_DAEMONS=(munged mariadbd slurmdbd slurmctld slurmd)   # in start order
CLUSTER_PARTITION=debug
CLUSTER_ACCOUNT=phasebench

cluster_missing_tools() {
    # the commands this needs that are not on PATH (bash builtins only)
    local t
    for t in munged mungekey mariadbd mariadb-install-db mariadb slurmdbd slurmctld slurmd \
             sbatch srun squeue sinfo sacct sacctmgr scancel scontrol python3; do
        command -v "$t" >/dev/null 2>&1 || printf '%s ' "$t"
    done
}

_cluster_ours() {
    # pid $1 is alive and runs with this cluster's slurm.conf in its environment
    { tr '\0' '\n' <"/proc/$1/environ"; } 2>/dev/null | grep -qxF "SLURM_CONF=$CLUSTER_DIR/slurm.conf"
}

_cluster_kill() {
    # stop pid $1 (SIGTERM, then SIGKILL after 20 s) if it is one of ours
    local pid=$1 i
    _cluster_ours "$pid" || return 0
    kill -TERM "$pid" 2>/dev/null || true
    for ((i = 0; i < 100; i++)); do _cluster_ours "$pid" || break; sleep 0.2; done
    _cluster_ours "$pid" && kill -KILL "$pid" 2>/dev/null
    wait "$pid" 2>/dev/null || true   # reaped, when it is a child of this shell
}

_cluster_stop_daemons() {
    local i f
    for ((i = ${#CLUSTER_DAEMONS[@]} - 1; i >= 0; i--)); do
        f=$CLUSTER_DIR/pids/${CLUSTER_DAEMONS[i]}.pid
        [[ -f $f ]] && _cluster_kill "$(<"$f")"
        rm -f "$f"
    done
}

cluster_stop() {
    # cancel what is queued or running, then stop the daemons (by pid); idempotent
    [[ -n ${CLUSTER_DIR:-} && -d $CLUSTER_DIR/pids ]] || return 0
    local i
    if [[ -f $CLUSTER_DIR/pids/slurmctld.pid ]] && _cluster_ours "$(<"$CLUSTER_DIR/pids/slurmctld.pid")"; then
        scancel --user="$(id -un)" 2>/dev/null || true
        for ((i = 0; i < 60; i++)); do
            [[ -z $(squeue -h -o %i 2>/dev/null) ]] && break
            sleep 1
        done
    fi
    _cluster_stop_daemons
}

_cluster_up() {
    # wait until "$@" succeeds; fail if daemon $1's process ends or the timeout passes
    local name=$1 log=$2 pid t0=$SECONDS
    shift 2
    pid=$(<"$CLUSTER_DIR/pids/$name.pid")
    until "$@" >/dev/null 2>&1; do
        if ! kill -0 "$pid" 2>/dev/null; then
            echo "cluster: $name exited at start (see $log)" >&2
            return 1
        fi
        if ((SECONDS - t0 >= ${CLUSTER_TIMEOUT:-60})); then
            echo "cluster: $name did not come up within ${CLUSTER_TIMEOUT:-60} s (see $log)" >&2
            return 1
        fi
        sleep 0.5
    done
}

_cluster_daemon() {
    # start daemon $1 (command "${@:2}", in the foreground) in the background, pid to pids/$1.pid
    local name=$1
    shift
    "$@" >>"$CLUSTER_DIR/log/$name.log" 2>&1 &
    echo $! >"$CLUSTER_DIR/pids/$name.pid"
}

_cluster_idle() {
    [[ $(sinfo -h -n "$CLUSTER_NODE" -o %T 2>/dev/null) == idle ]]
}

_cluster_write_conf() {
    local ports node
    read -r -a ports < <(python3 -c '
import socket
s = [socket.socket() for _ in range(4)]
for x in s: x.bind(("127.0.0.1", 0))
print(*[x.getsockname()[1] for x in s])')
    CLUSTER_DB_PORT=${ports[3]}
    node=$(slurmd -C | head -1)   # NodeName=HOST CPUs=... RealMemory=... as this host has them
    CLUSTER_NODE=$(sed -n 's/^NodeName=\([^ ]*\).*/\1/p' <<<"$node")
    cat >"$CLUSTER_DIR/slurm.conf" <<EOF
# one-node cluster of dem/cluster/onenode.sh (written at each start)
ClusterName=phasebench
SlurmctldHost=$CLUSTER_NODE(127.0.0.1)
SlurmctldPort=${ports[0]}
SlurmdPort=${ports[1]}
SlurmUser=$(id -un)
SlurmdUser=$(id -un)
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$CLUSTER_DIR/run/munge.socket
StateSaveLocation=$CLUSTER_DIR/state
SlurmdSpoolDir=$CLUSTER_DIR/spool/%n
SlurmctldPidFile=$CLUSTER_DIR/run/slurmctld.pid
SlurmdPidFile=$CLUSTER_DIR/run/slurmd.pid
SlurmctldLogFile=$CLUSTER_DIR/log/slurmctld.log
SlurmdLogFile=$CLUSTER_DIR/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
KillWait=10
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=${ports[2]}
AccountingStoragePass=$CLUSTER_DIR/run/munge.socket   # the munge socket for slurmdbd
AccountingStoreFlags=job_comment
JobAcctGatherType=jobacct_gather/linux
JobAcctGatherFrequency=10
$node NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=$CLUSTER_PARTITION Nodes=$CLUSTER_NODE Default=YES MaxTime=INFINITE State=UP
EOF
    CLUSTER_DB_PASS=$(od -An -N12 -tx1 /dev/urandom | tr -d ' \n')
    cat >"$CLUSTER_DIR/slurmdbd.conf" <<EOF
AuthType=auth/munge
AuthInfo=socket=$CLUSTER_DIR/run/munge.socket
DbdHost=localhost
DbdPort=${ports[2]}
SlurmUser=$(id -un)
PidFile=$CLUSTER_DIR/run/slurmdbd.pid
LogFile=$CLUSTER_DIR/log/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$CLUSTER_DB_PORT
StorageUser=slurm
StoragePass=$CLUSTER_DB_PASS
StorageLoc=slurm_acct_db
EOF
    chmod 600 "$CLUSTER_DIR/slurmdbd.conf"
    # snakemake-executor-plugin-slurm-jobstep runs each job as `srun ...` with every SLURM_*
    # variable but the job's ids removed, SLURM_CONF too: srun then looks in /etc/slurm, where
    # a real cluster keeps slurm.conf. This srun, first on the jobs' PATH, gives it back.
    mkdir -p "$CLUSTER_DIR/bin"
    printf '#!/bin/sh\nSLURM_CONF=%s exec %s "$@"\n' "$SLURM_CONF" "$CLUSTER_SRUN" >"$CLUSTER_DIR/bin/srun"
    chmod +x "$CLUSTER_DIR/bin/srun"
}

cluster_start() {
    # start the cluster in folder $1 (created; emptied first); exports SLURM_CONF
    CLUSTER_DIR=$(mkdir -p "$1" && cd "$1" && pwd)
    CLUSTER_SRUN=$(command -v srun)
    export SLURM_CONF=$CLUSTER_DIR/slurm.conf PATH=$CLUSTER_DIR/bin:$PATH
    if [[ -d $CLUSTER_DIR/pids ]]; then _cluster_stop_daemons; fi   # left by a run that was killed
    rm -rf "${CLUSTER_DIR:?}"/{bin,pids,run,log,munge,db,state,spool,slurm.conf,slurmdbd.conf}
    mkdir -p "$CLUSTER_DIR"/{pids,run,log,munge,state,spool}
    chmod 700 "$CLUSTER_DIR/munge"
    _cluster_write_conf
    local db=$CLUSTER_DIR/db sock=$CLUSTER_DIR/run/mariadb.sock
    mungekey --create --keyfile="$CLUSTER_DIR/munge/munge.key" || return 1
    # --force: a folder on the socket's path closed to others (a mktemp one, say) only warns
    _cluster_daemon munged munged -F --force --key-file="$CLUSTER_DIR/munge/munge.key" \
        --socket="$CLUSTER_DIR/run/munge.socket" --pid-file="$CLUSTER_DIR/run/munged.pid" \
        --log-file="$CLUSTER_DIR/log/munged.log" --seed-file="$CLUSTER_DIR/munge/munged.seed"
    _cluster_up munged "$CLUSTER_DIR/log/munged.log" munge -n -S "$CLUSTER_DIR/run/munge.socket" || return 1

    mariadb-install-db --no-defaults --user="$(id -un)" --datadir="$db" --auth-root-authentication-method=socket \
        --skip-test-db >>"$CLUSTER_DIR/log/mariadb-install.log" 2>&1 \
        || { echo "cluster: mariadb-install-db failed (see $CLUSTER_DIR/log/mariadb-install.log)" >&2; return 1; }
    _cluster_daemon mariadbd mariadbd --no-defaults --user="$(id -un)" --datadir="$db" --socket="$sock" \
        --port="$CLUSTER_DB_PORT" --bind-address=127.0.0.1 --skip-name-resolve --pid-file="$CLUSTER_DIR/run/mariadbd.pid"
    _cluster_up mariadbd "$CLUSTER_DIR/log/mariadbd.log" mariadb --no-defaults -S "$sock" -e 'select 1' || return 1
    mariadb --no-defaults -S "$sock" -e "CREATE USER 'slurm'@'127.0.0.1' IDENTIFIED BY '$CLUSTER_DB_PASS';
        GRANT ALL ON slurm_acct_db.* TO 'slurm'@'127.0.0.1';" || return 1

    _cluster_daemon slurmdbd slurmdbd -D
    _cluster_up slurmdbd "$CLUSTER_DIR/log/slurmdbd.log" sacctmgr -n list cluster || return 1
    # the cluster, and an account for the user (what --slurm-account / slurm_account names)
    sacctmgr -i add cluster phasebench >/dev/null &&
        sacctmgr -i add account "$CLUSTER_ACCOUNT" cluster=phasebench >/dev/null &&
        sacctmgr -i add user "$(id -un)" account="$CLUSTER_ACCOUNT" cluster=phasebench >/dev/null ||
        { echo "cluster: sacctmgr could not register the cluster (see $CLUSTER_DIR/log/slurmdbd.log)" >&2; return 1; }

    _cluster_daemon slurmctld slurmctld -D -f "$SLURM_CONF"
    _cluster_up slurmctld "$CLUSTER_DIR/log/slurmctld.log" scontrol ping || return 1
    _cluster_daemon slurmd slurmd -D -N "$CLUSTER_NODE" -f "$SLURM_CONF"
    _cluster_up slurmd "$CLUSTER_DIR/log/slurmd.log" _cluster_idle || return 1
}
