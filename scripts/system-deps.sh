#!/usr/bin/env bash
# System packages the project needs from the distribution:
#   always:           libusb-1.0 (Open3D loads it at import)
#   with "browser":   Chromium, for the tests that drive the annotation page and the HTML report
#                     in a real browser (those tests skip with the reason where it cannot be had)
#   with "slurm":     munge and SLURM's daemons and clients, for the tests that run the workflow on a
#                     throwaway one-node cluster (scripts/slurm_cluster.py; skipped where they cannot be had)
set -euo pipefail

apt_install() {
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get install -y -qq "$@" >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq "$@" >/dev/null; }
  elif command -v sudo >/dev/null && command -v apt-get >/dev/null; then
    sudo apt-get install -y -qq "$@" >/dev/null
  else
    return 1
  fi
}

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "system-deps: Open3D needs libusb-1.0 (Debian package libusb-1.0-0); installing it" >&2
  apt_install libusb-1.0-0 || {
    echo "system-deps: error: install libusb-1.0 with your package manager (Debian/Ubuntu: apt-get install libusb-1.0-0)" >&2
    exit 1
  }
fi

if { [ "${1:-}" = browser ] || [ "${2:-}" = browser ]; } && ! command -v chromium >/dev/null && ! command -v chromium-browser >/dev/null; then
  echo "system-deps: installing Chromium for the browser tests (Debian package chromium)" >&2
  apt_install chromium || echo "system-deps: warning: could not install Chromium; the browser tests will be skipped" >&2
fi
if [ "${1:-}" = slurm ] || [ "${2:-}" = slurm ]; then
  if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null \
     || ! command -v munged >/dev/null; then
    echo "system-deps: installing munge and SLURM for the cluster tests (Debian packages munge slurmctld slurmd slurm-client)" >&2
    apt_install --no-install-recommends munge slurmctld slurmd slurm-client \
      || echo "system-deps: warning: could not install SLURM; the cluster tests will be skipped" >&2
  fi
fi
exit 0
