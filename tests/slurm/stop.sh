#!/usr/bin/env bash
# Stop the daemons started by tests/slurm/start.sh, by their pid files. Idempotent.
# munged is left running unless GRANFLOW_SLURM_STOP_MUNGE=1 (other tools may use it).
set -uo pipefail
D="${GRANFLOW_SLURM_DIR:-/tmp/granflow-slurm}"

stop_pid_file() {
    local name="$1" pf="$2" pid
    [ -s "$pf" ] || { echo "stop.sh: $name not running (no $pf)"; return 0; }
    pid="$(cat "$pf")"
    if kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid"
        for _ in $(seq 1 40); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
        if kill -0 "$pid" 2>/dev/null; then
            echo "stop.sh: $name (pid $pid) ignored SIGTERM for 10s; sending SIGKILL"
            kill -KILL "$pid" 2>/dev/null || true
        fi
        echo "stop.sh: stopped $name (pid $pid)"
    else
        echo "stop.sh: $name not running (stale pid $pid)"
    fi
    rm -f "$pf"
}

stop_pid_file slurmd "$D/slurmd.pid"
stop_pid_file slurmctld "$D/slurmctld.pid"
if [ "${GRANFLOW_SLURM_STOP_MUNGE:-0}" = 1 ]; then
    stop_pid_file munged /run/munge/munged.pid
fi
exit 0
