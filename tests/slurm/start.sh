#!/usr/bin/env bash
# Start a single-node SLURM (slurmctld + slurmd on "localhost") for tests.
#
# - writes /etc/slurm/slurm.conf (an existing foreign one is backed up first);
# - keeps state, spool, logs and pid files under $GRANFLOW_SLURM_DIR
#   (default /tmp/granflow-slurm);
# - no accounting database: AccountingStorageType=accounting_storage/none, so
#   Snakemake must use `slurm-status-command: squeue`; MinJobAge=3600 keeps
#   finished jobs (and their final state, e.g. TIMEOUT) visible to squeue for the
#   whole smoke run, whose first jobs the test checks at its end (at 300 s, the
#   default, a 9-minute run on a loaded machine had forgotten them);
# - daemons run as root (SlurmUser=root), as CI does.
# Idempotent: a second call with the daemons alive only waits for the node.
# Stop with tests/slurm/stop.sh.
set -euo pipefail
export PATH="$PATH:/usr/sbin:/sbin"

D="${GRANFLOW_SLURM_DIR:-/tmp/granflow-slurm}"
CONF=/etc/slurm/slurm.conf
MARK="# written by granflow tests/slurm/start.sh"
WAIT_S="${GRANFLOW_SLURM_WAIT_S:-60}"

die() {
    echo "start.sh: ERROR: $*" >&2
    for f in "$D/log/slurmctld.log" "$D/log/slurmd.log" /var/log/munge/munged.log; do
        if [ -f "$f" ]; then echo "---- tail $f" >&2; tail -n 25 "$f" >&2; fi
    done
    exit 1
}
alive() { [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

[ "$(id -u)" -eq 0 ] || die "must run as root (it writes $CONF and starts munged/slurmd)"
for b in slurmctld slurmd sinfo scontrol munged munge unmunge; do
    command -v "$b" >/dev/null || die "$b not found; run tests/slurm/install.sh"
done

mkdir -p "$D/state" "$D/spool" "$D/log"

# ---------------------------------------------------------------- munge
mkdir -p /run/munge /var/log/munge /var/lib/munge /etc/munge
if [ ! -s /etc/munge/munge.key ]; then
    if command -v mungekey >/dev/null; then mungekey --create --keyfile=/etc/munge/munge.key
    else dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none; fi
fi
chown munge:munge /run/munge /var/log/munge /var/lib/munge /etc/munge /etc/munge/munge.key
chmod 0755 /run/munge; chmod 0700 /etc/munge /var/log/munge; chmod 0711 /var/lib/munge
chmod 0400 /etc/munge/munge.key
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
    su -s /bin/sh munge -c munged || die "munged did not start"
    for _ in $(seq 1 20); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.25; done
fi
munge -n | unmunge | grep -q 'STATUS: *Success' || die "munge -n | unmunge does not report Success"

# ---------------------------------------------------------------- slurm.conf
cpus="$(nproc)"
# slurmd -C prints the hardware it sees: "... RealMemory=24105"; configure less,
# or slurmd drains the node ("Low RealMemory") when other processes use memory.
hw_mem="$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' | head -n1)"
[ -n "$hw_mem" ] || die "could not read RealMemory from 'slurmd -C'"
margin=$(( hw_mem / 10 > 1024 ? hw_mem / 10 : 1024 ))
mem=$(( hw_mem - margin ))
[ "$mem" -ge 1024 ] || die "only ${hw_mem} MB memory; need at least 2 GB for the test cluster"

new_conf="$(cat <<CONF
$MARK
# state, spool and logs: $D
ClusterName=granflow
SlurmctldHost=localhost
AuthType=auth/munge
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
ReturnToService=2
MinJobAge=3600
KillWait=5
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$D/state
SlurmdSpoolDir=$D/spool
SlurmctldPidFile=$D/slurmctld.pid
SlurmdPidFile=$D/slurmd.pid
SlurmctldLogFile=$D/log/slurmctld.log
SlurmdLogFile=$D/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
NodeName=localhost CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP
CONF
)"

mkdir -p /etc/slurm
if [ -f "$CONF" ] && ! head -n1 "$CONF" | grep -qF "$MARK"; then
    bak="$CONF.granflow-backup.$(date +%s)"
    cp -p "$CONF" "$bak"
    echo "start.sh: backed up existing $CONF to $bak"
fi
if ! { [ -f "$CONF" ] && [ "$(cat "$CONF")" = "$new_conf" ]; }; then
    if alive "$D/slurmctld.pid" || alive "$D/slurmd.pid"; then
        echo "start.sh: slurm.conf changed; restarting daemons"
        bash "$(dirname "$0")/stop.sh"
    fi
    printf '%s\n' "$new_conf" > "$CONF"
fi

# ---------------------------------------------------------------- daemons
t0=$(date +%s)
if ! alive "$D/slurmctld.pid"; then
    # -c: cold start, forget jobs of earlier test runs
    slurmctld -c || die "slurmctld failed to start"
fi
for _ in $(seq 1 40); do scontrol ping 2>/dev/null | grep -q 'is UP' && break; sleep 0.25; done
scontrol ping 2>/dev/null | grep -q 'is UP' || die "slurmctld does not answer 'scontrol ping'"
if ! alive "$D/slurmd.pid"; then
    # -N: the node name in slurm.conf; container hostnames are random
    slurmd -N localhost || die "slurmd failed to start"
fi

state=""
for _ in $(seq 1 $(( WAIT_S * 2 ))); do
    state="$(sinfo -h -n localhost -o '%T' 2>/dev/null | head -n1)"
    case "$state" in
        idle|mixed|allocated) break ;;
        down*|drain*|drained*)
            scontrol update nodename=localhost state=resume 2>/dev/null \
                || scontrol update nodename=localhost state=idle 2>/dev/null || true ;;
    esac
    alive "$D/slurmd.pid" || die "slurmd exited (node state '$state')"
    sleep 0.5
done
case "$state" in
    idle|mixed|allocated) ;;
    *) die "node localhost is '$state' after ${WAIT_S}s, not idle; reason: $(sinfo -h -R -o '%E' 2>/dev/null)" ;;
esac
echo "start.sh: SLURM up in $(( $(date +%s) - t0 ))s: node localhost $state, CPUs=$cpus RealMemory=${mem}MB, dir $D"
sinfo
