#!/usr/bin/env bash
# System packages of the output tests, installed only when absent (as root, Debian):
#   chromium       headless browser of tests/test_page.py (results/index.html)
#   udunits-bin    UDUNITS-2 (libudunits2-0) for the CF checks of tests/test_cf.py
set -euo pipefail
need=()
command -v chromium >/dev/null || need+=(chromium)
command -v udunits2 >/dev/null || need+=(udunits-bin libudunits2-0)
if ((${#need[@]})); then
  echo "installing ${need[*]}"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
fi
