#!/usr/bin/env bash
# A one-node SLURM cluster for tests/slurm.rs: munged, slurmctld and slurmd on
# this machine, with every file (config, key, state, spool, logs, pid files)
# under one directory, so nothing outside it is touched.
#
#   tests/slurm/cluster.sh start DIR   write DIR/slurm.conf, start the daemons,
#                                      wait until the node is idle
#   tests/slurm/cluster.sh stop DIR    stop what `start` started
#
# Clients find the cluster with SLURM_CONF=DIR/slurm.conf. Needs root (the
# daemons run as root, SlurmUser=root) and Debian's slurm-wlm and munge, which
# scripts/setup.sh installs. No accounting, no cgroups (proctrack/linuxproc,
# task/none): it runs where systemd and cgroups are not available.
set -euo pipefail

cmd=${1:-}
dir=${2:-}
if [[ -z $cmd || -z $dir ]]; then
  echo "usage: $0 start|stop DIR" >&2
  exit 2
fi
mkdir -p "$dir"
dir=$(cd "$dir" && pwd)
ctld_port=${MLRL_SLURMCTLD_PORT:-16817}
slurmd_port=${MLRL_SLURMD_PORT:-16818}

# Stops the daemon whose pid file is $1, waiting up to 10 s before SIGKILL.
stop_pid() {
  local file=$1 pid
  [[ -f $file ]] || return 0
  pid=$(cat "$file")
  rm -f "$file"
  [[ -n $pid ]] && kill -0 "$pid" 2>/dev/null || return 0
  kill -TERM "$pid" 2>/dev/null || true
  for _ in $(seq 100); do
    kill -0 "$pid" 2>/dev/null || return 0
    sleep 0.1
  done
  kill -KILL "$pid" 2>/dev/null || true
}

case "$cmd" in
start)
  for bin in /usr/sbin/munged /usr/sbin/slurmctld /usr/sbin/slurmd sbatch sinfo; do
    command -v "$bin" >/dev/null || {
      echo "$0: $bin is missing: run scripts/setup.sh (it installs slurm-wlm and munge)" >&2
      exit 1
    }
  done
  host=$(hostname -s)
  # slurmd refuses a node that claims more memory than it has: stay below it.
  mem_mb=$(awk '/^MemTotal:/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
  mkdir -p "$dir/state" "$dir/spool" "$dir/munge"
  chmod 700 "$dir/munge"
  cat >"$dir/slurm.conf" <<EOF
# Written by tests/slurm/cluster.sh: a one-node test cluster.
ClusterName=mlrltest
SlurmctldHost=$host
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$dir/munge/munge.socket
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=2
MinJobAge=300
NodeName=$host CPUs=2 RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
  [[ -f $dir/munge/munge.key ]] || {
    dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
    chmod 400 "$dir/munge/munge.key"
  }
  /usr/sbin/munged --force --key-file="$dir/munge/munge.key" \
    --socket="$dir/munge/munge.socket" --pid-file="$dir/munged.pid" \
    --log-file="$dir/munged.log" --seed-file="$dir/munge/munged.seed"
  export SLURM_CONF=$dir/slurm.conf
  /usr/sbin/slurmctld -f "$SLURM_CONF"
  /usr/sbin/slurmd -f "$SLURM_CONF"
  for _ in $(seq 300); do
    state=$(sinfo --noheader --Node --format=%T 2>/dev/null || true)
    if [[ $state == idle* ]]; then
      echo "cluster up: node $host idle (SLURM_CONF=$SLURM_CONF)"
      exit 0
    fi
    sleep 0.1
  done
  echo "$0: the node did not become idle in 30 s (sinfo: ${state:-nothing}); logs in $dir" >&2
  tail -n 20 "$dir"/*.log >&2 || true
  exit 1
  ;;
stop)
  stop_pid "$dir/slurmd.pid"
  stop_pid "$dir/slurmctld.pid"
  stop_pid "$dir/munged.pid"
  ;;
*)
  echo "usage: $0 start|stop DIR" >&2
  exit 2
  ;;
esac
