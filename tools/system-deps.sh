#!/usr/bin/env bash
# What the tests need beyond Python, from Debian's packages: a real X server (Xvfb), a real browser (chromium and
# chromedriver), the robot firmware's toolchain and simulator (gcc-avr, avr-libc, simavr, libsimavr-dev, avrdude),
# systemd's checker and systemd-nspawn (the deployment units' tests).
# Installs only what is missing (apt-get; sudo when not root), so no test skips for want of a tool.
set -euo pipefail
# package  file-that-shows-it-is-there
want=(
  "xvfb /usr/bin/Xvfb"
  "x11-utils /usr/bin/xdpyinfo"
  "chromium /usr/bin/chromium"
  "chromium-driver /usr/bin/chromedriver"
  "gcc-avr /usr/bin/avr-gcc"
  "avr-libc /usr/lib/avr/include/avr/io.h"
  "simavr /usr/bin/simavr"
  "libsimavr-dev /usr/include/simavr/sim_avr.h"
  "avrdude /usr/bin/avrdude"
  "systemd /usr/bin/systemd-analyze"
  "systemd-container /usr/bin/systemd-nspawn"
)
command -v node >/dev/null && command -v npm >/dev/null || want+=("nodejs /usr/bin/node" "npm /usr/bin/npm")
missing=()
for w in "${want[@]}"; do
  set -- $w
  [ -e "$2" ] || missing+=("$1")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "system-deps: installing ${missing[*]}" >&2
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
$SUDO apt-get update -q
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
