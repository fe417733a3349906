#!/usr/bin/env bash
# Install stereopipe into ./.venv on a fresh Debian/Ubuntu machine.
#   scripts/install.sh          runtime dependencies
#   scripts/install.sh --test   plus the test extras
# torch is installed first as the pinned CPU wheel 2.13.0, so pip never resolves an unpinned
# (multi-GB CUDA) torch; see DEVELOPERS.md.
set -euo pipefail
cd "$(dirname "$0")/.."
extras=""
[ "${1:-}" = "--test" ] && extras="[test]"

# System packages: Open3D needs libusb-1.0 at import time; the tests inject faults with strace and
# render the HTML report in headless Chromium (Debian's chromium package).
apt_pkgs=""
ldconfig -p 2>/dev/null | grep -q libusb-1.0 || apt_pkgs="libusb-1.0-0"
[ -n "$extras" ] && ! command -v strace >/dev/null && apt_pkgs="$apt_pkgs strace"
[ -n "$extras" ] && ! command -v chromium >/dev/null && apt_pkgs="$apt_pkgs chromium"
if [ -n "$apt_pkgs" ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  # shellcheck disable=SC2086
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $apt_pkgs >/dev/null
fi

[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "torch==${STEREOPIPE_TORCH:-2.13.0}"
.venv/bin/python -m pip install -q -e ".${extras}"
