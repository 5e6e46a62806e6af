#!/usr/bin/env bash
# Install a single-node SLURM (Debian 12: slurm-wlm 22.05) and munge, only when missing.
# Idempotent: does nothing when slurmctld, slurmd, sbatch, munged and unmunge are on PATH.
# Runs `apt-get update` only when the first install attempt cannot find the packages.
set -euo pipefail

need=(slurmctld slurmd sbatch squeue sinfo scontrol munged munge unmunge)
missing=()
for b in "${need[@]}"; do
    command -v "$b" >/dev/null 2>&1 || PATH="$PATH:/usr/sbin:/sbin" command -v "$b" >/dev/null 2>&1 || missing+=("$b")
done
if [ ${#missing[@]} -eq 0 ]; then
    echo "install.sh: slurm and munge already installed ($(dpkg-query -W -f='${Version}' slurmctld 2>/dev/null || echo unknown version))"
    exit 0
fi
echo "install.sh: missing ${missing[*]}; installing slurm-wlm munge"

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null 2>&1 || { echo "install.sh: not root and no sudo; install slurm-wlm munge by hand" >&2; exit 1; }
    SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
pkgs=(slurm-wlm munge)
if ! $SUDO apt-get install -y --no-install-recommends "${pkgs[@]}"; then
    echo "install.sh: apt-get install failed; running apt-get update and retrying"
    $SUDO apt-get update
    $SUDO apt-get install -y --no-install-recommends "${pkgs[@]}"
fi
echo "install.sh: installed slurm $(dpkg-query -W -f='${Version}' slurmctld)"
