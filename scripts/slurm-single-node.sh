#!/usr/bin/env bash
# A single-node SLURM on this machine, to try vertexflow's cluster path on a laptop and for
# the live tests (tests/test_slurm.py). Debian or Ubuntu, as root: installs slurm-wlm and
# munge when missing, writes a minimal slurm.conf for this host (all its cores in one
# partition, no accounting, no cgroups), starts munged, slurmctld and slurmd, and waits until
# the node is idle. Run it again to restart them. It prints one line and exits non-zero where
# a scheduler cannot be started (no root, no packages), so that callers can skip.
#
#   sudo bash scripts/slurm-single-node.sh
#   vertexflow sweep sweep.toml --out study/ --cluster slurm --jobs 1 --cores-per-job 2
set -uo pipefail

say() { echo "slurm-single-node: $*"; }
if [ "$(id -u)" -ne 0 ]; then say "needs root (it installs packages and starts daemons)"; exit 3; fi
if ! command -v slurmctld >/dev/null 2>&1 || ! command -v munged >/dev/null 2>&1; then
    export DEBIAN_FRONTEND=noninteractive
    (apt-get install -y -q slurm-wlm munge >/dev/null 2>&1 \
        || (apt-get update -q >/dev/null 2>&1 && apt-get install -y -q slurm-wlm munge >/dev/null 2>&1)) \
        || { say "could not install slurm-wlm and munge"; exit 3; }
fi

host=$(hostname -s)
cpus=$(nproc)
mem=$(awk '/MemTotal/ {print int($2 / 1024 * 0.8)}' /proc/meminfo)
conf=/etc/slurm/slurm.conf
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
cat > "$conf" <<EOF
# Written by vertexflow's scripts/slurm-single-node.sh: one node, this host.
ClusterName=vertexflow
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
# Ended jobs stay visible to scontrol for 10 minutes: the sweep reads why a job ended.
MinJobAge=600
KillWait=5
SlurmdTimeout=30
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
EOF

# munge: a key of its own, then the daemon as the munge user.
if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
fi
id munge >/dev/null 2>&1 && chown -R munge: /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null
chmod 400 /etc/munge/munge.key
pkill -x slurmd 2>/dev/null; pkill -x slurmctld 2>/dev/null; pkill -x munged 2>/dev/null; sleep 1
if id munge >/dev/null 2>&1; then
    runuser -u munge -- munged --force || { say "munged did not start"; exit 3; }
else
    munged --force || { say "munged did not start"; exit 3; }
fi
slurmctld -c -f "$conf" || { say "slurmctld did not start (see /var/log/slurm/slurmctld.log)"; exit 3; }
slurmd -c -f "$conf" || { say "slurmd did not start (see /var/log/slurm/slurmd.log)"; exit 3; }

for _ in $(seq 60); do
    state=$(sinfo -h -o %T 2>/dev/null | head -1)
    case "$state" in
        idle*|mixed*|alloc*) say "up: node $host, $cpus cores, partition debug ($state)"; exit 0 ;;
        down*|drain*) scontrol update nodename="$host" state=resume >/dev/null 2>&1 ;;
    esac
    sleep 1
done
say "the node did not become idle within a minute (sinfo: ${state:-no answer})"
exit 3
