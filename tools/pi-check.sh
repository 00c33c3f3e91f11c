#!/usr/bin/env bash
# `make pi-check`: the Pi's half on a Pi's own system. Builds an arm64 Debian 12 root from nothing (debootstrap
# and qemu-user-static from Debian's packages; Raspberry Pi OS Bookworm is that system), installs the project in
# it with its own `make setup` (wheels only), and runs `swarmlight up --role pi` inside it (emulated arm64),
# joined over zenoh TCP to `swarmlight up --role pc` on this machine, on the simulated arena in lockstep. The PC
# side records, and `replay --check` must pass on that recording.
#
# Environment: PI_ROOT (the root, default build/pi-root; kept between runs, `rm -rf` it to build anew), PI_OUT
# (logs, recording, summary: build/pi-check), PI_ROBOTS (8), PI_SECONDS (simulated s, 30), PI_PORT (7463),
# PI_SECURE=1 (both roles on the TLS bus, each with its own identity from `swarmlight keys make`).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD
ROOT=${PI_ROOT:-build/pi-root}
OUT=${PI_OUT:-build/pi-check}
ROBOTS=${PI_ROBOTS:-8}
SIM_S=${PI_SECONDS:-30}
PORT=${PI_PORT:-7463}
SECURE=${PI_SECURE:-0}
SUITE=bookworm
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
say() { printf 'pi-check: %s\n' "$*" >&2; }
t_start=$(date +%s)
mkdir -p "$OUT"
ROOT=$(realpath -m "$ROOT")
OUT=$(realpath "$OUT")

# ---- 1. the host's tools: debootstrap, qemu's arm64 user emulation and its binfmt_misc entry
missing=()
command -v debootstrap >/dev/null || missing+=(debootstrap)
[ -e /usr/bin/qemu-aarch64-static ] || missing+=(qemu-user-static)
command -v update-binfmts >/dev/null || missing+=(binfmt-support)
if [ ${#missing[@]} -gt 0 ]; then
  say "installing ${missing[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
[ -e /proc/sys/fs/binfmt_misc/register ] || $SUDO mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
[ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] || $SUDO update-binfmts --enable qemu-aarch64
grep -q '^flags: .*F' /proc/sys/fs/binfmt_misc/qemu-aarch64 || {
  say "binfmt_misc's qemu-aarch64 entry lacks the F flag: a chroot cannot find its interpreter"; exit 2; }

# ---- 2. the arm64 Debian 12 root, from the same Debian mirror this machine's apt uses
mirror=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/*.sources 2>/dev/null || true)
[ -n "$mirror" ] || mirror=$(awk '$1 == "deb" {print $2; exit}' /etc/apt/sources.list 2>/dev/null || true)
[ -n "$mirror" ] || { say "no Debian mirror in this machine's apt sources"; exit 2; }
PACKAGES=python3,python3-venv,python3-pip,make,ca-certificates,procps,iproute2
if [ ! -e "$ROOT/.swarmlight-root" ]; then
  say "building the arm64 $SUITE root in $ROOT (debootstrap, emulated second stage)"
  t0=$(date +%s)
  $SUDO rm -rf "$ROOT"
  $SUDO debootstrap --arch=arm64 --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOT" "$mirror" \
    > "$OUT/debootstrap.log" 2>&1 || { tail -20 "$OUT/debootstrap.log" >&2; exit 1; }
  echo "$(( $(date +%s) - t0 ))" | $SUDO tee "$ROOT/.swarmlight-root" >/dev/null
fi
say "root: $(cat "$ROOT/.swarmlight-root") s to build, $(chroot "$ROOT" dpkg-query -W | wc -l) packages," \
    "$(chroot "$ROOT" uname -m), $(chroot "$ROOT" python3 --version)"

# ---- 3. the project in it, installed by its own `make setup` (binary wheels only)
mounts=(proc sys dev dev/pts dev/shm)
cleanup() {
  for m in $(printf '%s\n' "${mounts[@]}" | tac); do
    mountpoint -q "$ROOT/$m" && $SUDO umount -l "$ROOT/$m" || true
  done
  for p in ${pc_pid:-} ${pi_pid:-}; do pkill -P "$p" 2>/dev/null; kill "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
$SUDO mount -t proc proc "$ROOT/proc"
for m in sys dev dev/pts dev/shm; do
  mountpoint -q "$ROOT/$m" || $SUDO mount --bind "/$m" "$ROOT/$m"
done
$SUDO cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf"
# the certificate authorities this machine's pip trusts (a site's TLS proxy among them), for the root's pip
host_ca=${PIP_CERT:-$(python3 -m pip config get global.cert 2>/dev/null || true)}
[ -n "$host_ca" ] && [ -f "$host_ca" ] || host_ca=/etc/ssl/certs/ca-certificates.crt
$SUDO cp -L "$host_ca" "$ROOT/etc/ssl/host-pip-ca.crt"
APP=/opt/swarmlight
$SUDO mkdir -p "$ROOT$APP"
# the committed tree (as a clone would have it), over what an earlier run left; its .venv is kept
git ls-files -z | tar --null -T - -c | $SUDO tar -x -C "$ROOT$APP"
in_root() { $SUDO chroot "$ROOT" /usr/bin/env -i HOME=/root PATH=/usr/local/bin:/usr/bin:/bin LANG=C.UTF-8 \
  PIP_ONLY_BINARY=:all: PIP_NO_BINARY=swarmlight PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_DEFAULT_TIMEOUT=180 \
  PIP_CERT=/etc/ssl/host-pip-ca.crt \
  PYTHONUNBUFFERED=1 "$@"; }
say "make setup in the root (pip, emulated)"
t0=$(date +%s)
in_root /bin/sh -c "cd $APP && make setup" > "$OUT/setup.log" 2>&1 || { tail -30 "$OUT/setup.log" >&2; exit 1; }
say "setup: $(( $(date +%s) - t0 )) s; wheels: $(in_root $APP/.venv/bin/python -m pip list --format=freeze \
  | grep -v '^swarmlight' | tr '\n' ' ')"
in_root $APP/.venv/bin/python -m pip list --format=freeze > "$OUT/wheels.txt"

# ---- 4. the two roles: the Pi's in the root (arm64, emulated), the PC's here
rm -f "$OUT/pc.mcap" "$OUT/pc.json"
sec_pi=() sec_pc=()
scheme=tcp
if [ "$SECURE" = 1 ]; then
  scheme=tls
  keys="$OUT/keys"
  rm -rf "$keys"
  .venv/bin/swarmlight keys make "$keys" --host 127.0.0.1 > "$OUT/keys.log"
  $SUDO rm -rf "$ROOT/etc/swarmlight/keys" && $SUDO mkdir -p "$ROOT/etc/swarmlight" && \
    $SUDO cp -r "$keys" "$ROOT/etc/swarmlight/keys"
  sec_pi=(--secure /etc/swarmlight/keys)          # every service joins with its own identity (its key pair)
  sec_pc=(--secure "$keys")
fi
# the simulated world (the arena) on the PC, so the Pi runs what it runs on hardware, capture and project (an arena
# rendered on arm64 is not byte for byte the x86 one: checked replay on the PC then differs at its camera frames)
printf '[roles]\npc = ["arena"]\n' > "$OUT/pi-check.toml"
$SUDO mkdir -p "$ROOT/etc/swarmlight" && $SUDO cp "$OUT/pi-check.toml" "$ROOT/etc/swarmlight/pi-check.toml"
# emulated arm64 runs the Pi's side many times slower: lockstep waits for it, and no wall-clock limit gives up early
common=(--robots "$ROBOTS" --seed 3 --duration "$SIM_S" --lockstep --no-view --stall-timeout 900)
ep="$scheme/127.0.0.1:$PORT"
say "up --role pi (arm64) listening on $ep, up --role pc here"
t0=$(date +%s)
in_root /bin/sh -c "cd $APP && exec .venv/bin/swarmlight up --role pi --listen $ep \
  --no-multicast --no-record --logs /tmp/pi-logs --config /etc/swarmlight/pi-check.toml ${common[*]} \
  ${sec_pi[*]}" > "$OUT/pi.log" 2>&1 &
pi_pid=$!
.venv/bin/swarmlight up --role pc --connect "$ep" --no-multicast --record "$OUT/pc.mcap" \
  --summary "$OUT/pc.json" --logs "$OUT/pc-logs" --config "$OUT/pi-check.toml" "${common[@]}" "${sec_pc[@]}" \
  > "$OUT/pc.log" 2>&1 &
pc_pid=$!
pc_rc=0; wait "$pc_pid" || pc_rc=$?
pc_pid=""
# a PC side that failed leaves the Pi's waiting for the loop (lockstep): stopped, not waited out
[ $pc_rc -eq 0 ] || { pkill -P "$pi_pid" 2>/dev/null; kill "$pi_pid" 2>/dev/null || true; }
pi_rc=0; wait "$pi_pid" || pi_rc=$?
pi_pid=""
run_s=$(( $(date +%s) - t0 ))
[ $pc_rc -eq 0 ] || { say "the PC side exited $pc_rc"; tail -20 "$OUT/pc.log" >&2; exit 1; }
[ $pi_rc -eq 0 ] || { say "the Pi side exited $pi_rc"; tail -20 "$OUT/pi.log" >&2; exit 1; }
.venv/bin/python - "$OUT/pc.json" "$run_s" <<'EOF'
import json, sys
t = json.load(open(sys.argv[1]))["total"]
acked = t["packets_acked"] / max(1, t["packets_sent"])
print(f"pi-check: {sys.argv[2]} s of wall time; packets {t['packets_sent']} sent, {t['packets_acked']} acked "
      f"({acked:.1%}), {t['packets_failed']} failed, {t['commands_wrong']} wrong", file=sys.stderr)
sys.exit(0 if acked >= 0.99 and t["commands_wrong"] == 0 else 1)
EOF
say "replay --check of the PC's recording"
.venv/bin/swarmlight replay "$OUT/pc.mcap" --check > "$OUT/replay-check.log" 2>&1 || {
  tail -20 "$OUT/replay-check.log" >&2; exit 1; }
tail -3 "$OUT/replay-check.log" >&2
say "passed in $(( $(date +%s) - t_start )) s"
